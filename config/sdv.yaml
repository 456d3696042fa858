# Parameters of the sdv graph, in the ROS 2 params-file format. Read by `sdv-graph`
# (each node gets `--ros-args --params-file` this file) and by launch/sdv.launch.py, so
# both start the same graph. Command-line choices (sdv-graph --family ...) override it.
# Every value under a node is that node's own declared default (a test holds them equal),
# so `ros2 run` with no parameters starts the same graph; `/**` is the graph's one choice
# beyond the defaults.
/**:
  ros__parameters:
    use_sim_time: true           # node clocks follow town_sim's /clock, as message stamps do (timeouts stay in wall time)
town_sim:
  ros__parameters:
    town_family: dense
    town_seed: 1100
    episode_seed: 3
    weather: clear_noon
    npc_count: 4
    camera_width: 200
    camera_height: 88
    mode: lockstep
    lockstep_timeout_s: 1.0
    max_frames: 0
segmenter:
  ros__parameters:
    input_width: 200
    input_height: 88
    threads: 1
instruction_encoder:
  ros__parameters:
    understand: true
    understanding: learned       # the judge of what an instruction means: the understanding model (or: rules, the grammar's word list)
    max_rate_hz: 10.0
    operator_public_key: ""      # set (sdv-keystore create) to take only signed instructions
policy:
  ros__parameters:
    longitudinal: target_speed
    threads: 1
    input_timeout_s: 1.0
    decision: landmarks          # memory policy: counted steps, building steps by the landmark reader, and a stop with a reason when the instruction is done or wrong (or: supervised, counted, network)
    rules: default               # supervised / landmark decisions: stop_sign, red_light, lane_guard (or: none, or names, adding vehicle_ahead)
expert:
  ros__parameters:
    behaviour: normal
    decisions: 1
benchmark:
  ros__parameters:
    status_every: 10
viewer:
  ros__parameters:
    host: 127.0.0.1
    port: 8765
    max_rate_hz: 10.0
    jpeg_quality: 80
    scale: 3
