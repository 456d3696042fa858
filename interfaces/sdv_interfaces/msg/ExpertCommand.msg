# expert/command: the route planner and PID expert's answer to a frame: the low-level
# command, the clean control (a dataset's labels; the executed control on vehicle/control
# may carry injected steering noise), and where the car stands against the route (the
# safety driver's advice, the privileged baselines' guidance). header.stamp is the frame's.
std_msgs/Header header

string command         # the low-level command's name: LANE_FOLLOW, LEFT, RIGHT, STRAIGHT, ...
int32 command_id       # its id (sdv_sim.commands.LowLevelCommand)
float32 goal_forward   # the destination in the car's frame, m ahead
float32 goal_left      # m to the left
float32 steer          # the clean control
float32 throttle
float32 brake
float32 target_speed   # m/s
string reason          # why this target speed (cruise, a light, a sign, a vehicle, the destination, ...)
float32 remaining_m    # route left to drive
bool done              # the destination is reached
bool noise_active      # steering noise is being injected on this frame
float32 lateral_m      # the car's offset from the route, + left
float32 heading_error  # rad, + left
