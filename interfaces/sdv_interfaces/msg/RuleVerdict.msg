# One rule of the road acting on a frame (sdv_control/policy/rules): what it acts on, how
# far away, and in words. Only rules that act on the frame are listed.
string rule          # stop_sign, red_light, vehicle_ahead, lane_guard
float32 distance_m   # to what the rule acts on (lane_guard: the exit's clearance)
float32 steer_added  # lane_guard: the steering it added; 0 for the others
string reason
