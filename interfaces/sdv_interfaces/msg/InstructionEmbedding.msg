# instruction/embedding: the instruction in force as the instruction encoder's vector
# (latched). A policy refuses an embedding from an encoder other than the one it was
# trained with, so the encoder names itself.
std_msgs/Header header   # stamp: when it was put in force (the encoder's clock)
string encoder           # the encoder's identity (sdv_language.encoder.identity)
float32[] embedding
