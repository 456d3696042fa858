# vehicle/control: the steering wheel and the pedals for one frame (CARLA's
# carla_msgs/CarlaEgoVehicleControl, reduced to what town_sim takes).
# header.stamp is the sim time of the frame answered: in lockstep, town_sim steps on the
# control whose stamp equals the frame's and counts any other as stale.
# header.frame_id is base_link.
std_msgs/Header header

float32 steer     # -1..1, positive steers left
float32 throttle  # 0..1
float32 brake     # 0..1
