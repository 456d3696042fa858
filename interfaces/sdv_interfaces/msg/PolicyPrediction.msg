# policy/prediction: what the policy decided on one frame and why, beside the
# VehicleControl it published. header.stamp is the frame's sim time.
std_msgs/Header header

bool ok                   # false: the frame was refused (reason says why) and the car brakes
string reason
string command            # the low-level command (branch) taken: follow, left, right, straight
float32 steer             # the control published (braked when not ok)
float32 throttle
float32 brake
float32 speed             # m/s, the car's speed on this frame
float32 target_speed      # m/s, the target-speed head's answer
uint32 instruction_seq    # instructions received so far; names the one this frame used
string stopped            # why the supervisor holds the car; empty while it drives
string governing          # the rule that set the pedals, or "network"

# the command head: one probability per command name
string[] command_names
float32[] command_probs

# the auxiliary heads
float32 light_present     # probability a traffic light is in view
string light_state
string[] light_names
float32[] light_probs
float32 light_distance_m  # the lamp reader's distance to the light; NaN without one
float32 limit_present
int32 limit_kmh

# the memory policy's progress through the instruction (has_progress false for others)
bool has_progress
int32 junctions_passed
int32 turns_made
int32 step
bool in_junction
string[] manoeuvres
int32 bends
float32 landmark_evidence # decision landmarks on a building step; NaN otherwise

RuleVerdict[] verdicts    # the rules acting on this frame
