# sim/events: the episode's running counters after a frame, and that frame's events.
# header.stamp is the frame's sim time. The counters restart at each episode.
std_msgs/Header header

uint32 collisions_vehicle
uint32 collisions_static
uint32 lane_invasions
uint32 off_road
uint32 red_light_runs
uint32 stop_sign_runs
uint32 invalid_controls   # controls that were not finite: applied as a full brake
uint32 clamped_controls   # controls outside their range: clamped
uint32 lockstep_timeouts  # frames stepped braked because no control came in time
uint32 stale_controls     # controls stamped for another frame: dropped (town_sim's count)
float32 distance_m        # driven this episode

SimEvent[] events         # this frame's
