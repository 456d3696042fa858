# A building the camera sees on a frame (the landmark labels): its id in the town, its
# description in the towns' words, how many pixels of the image it covers and how far.
int32 id
string description   # e.g. "small grey gallery house"
uint32 pixels
float32 distance_m
