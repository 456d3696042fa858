# sim/ground_truth: the privileged labels of a frame (the auxiliary heads' targets, the
# expert's and the benchmark's knowledge of lights and signs). header.stamp is the
# frame's sim time. A distance is NaN where there is nothing to measure to.
std_msgs/Header header

# the traffic light that governs the car's lane ahead, within 25 m of its stop line
bool light_present
int32 light_id               # -1 without one
string light_state           # red, yellow, green; "none" without one
float32 light_distance_m     # to its stop line

# the speed limit in force, and a limit sign ahead
int32 speed_limit_kmh
bool limit_sign_present
int32 limit_sign_kmh         # 0 without one
float32 limit_sign_distance_m

# a stop sign ahead
bool stop_sign_present
int32 stop_sign_id           # -1 without one
float32 stop_sign_distance_m

int32 lane_id                # the lane the car is on; -1 off the lane graph

VisibleBuilding[] visible_buildings
