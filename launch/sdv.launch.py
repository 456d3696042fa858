"""ros2 launch sdv sdv.launch.py [agent:=policy|expert] [family:=dense] [town_seed:=1100]
    [episode_seed:=3] [weather:=clear_noon] [npcs:=4] [checkpoint:=memory.pt] [benchmark:=false]
    [viewer:=false] [viewer_port:=8765] [instruction:="turn left at the next junction"]
    [operator_key:=keys] [config:=share/sdv/config/sdv.yaml] [domain:=0] [duration:=0]

The graph `sdv-graph` starts, for a full ROS 2 install, with the same options (sdv-graph's
`--town-seed` is `town_seed:=` here): town_sim, segmenter (policy only),
instruction_encoder and the agent, each its own process, all reading the params file
(share/sdv/config/sdv.yaml unless `config:=`) with the options on top, built by the same
function as sdv-graph's (sdv_bench.graph.node_overrides; an empty option keeps the file's
value). `benchmark:=true` adds the benchmark node, `viewer:=true` the Foxglove viewer (on
`viewer_port`); `instruction:=` is said with sdv-say once the graph is up (5 s after
launch); `operator_key:=` (a folder or operator.pub) puts the encoder in authenticated mode;
`domain:=` sets ROS_DOMAIN_ID for every node; `duration:=` seconds shuts the launch down
(0 = until Ctrl-C). sdv-graph's `--graph-png` has no launch equivalent (the ROS tools
draw the graph: rqt_graph).

Not run by sdv's tests: `launch` and `launch_ros` are not installable from the
registries; the tests parse this file and check it declares every sdv-graph option.
"""

import os

from ament_index_python.packages import get_package_prefix, get_package_share_directory
from launch.actions import DeclareLaunchArgument, ExecuteProcess, OpaqueFunction, SetEnvironmentVariable, Shutdown, TimerAction
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

from launch import LaunchDescription

# name, default, description: every option of sdv-graph (empty: the params file's value)
ARGUMENTS = (
    ("agent", "policy", "who drives: policy (the memory policy, with the segmenter) or expert"),
    ("family", "", "town family"),
    ("town_seed", "", "town seed"),
    ("episode_seed", "", "episode seed: spawn, NPCs, sensor noise"),
    ("weather", "", "weather preset"),
    ("npcs", "", "NPC vehicles"),
    ("checkpoint", "", "policy checkpoint (empty: the shipped main driver)"),
    ("benchmark", "false", "also start the benchmark node"),
    ("viewer", "false", "also start the Foxglove viewer"),
    ("viewer_port", "", "the viewer's WebSocket port (empty: 8765; 0 = any free one)"),
    ("instruction", "", "say this instruction once the graph is up"),
    ("operator_key", "", "operator's public key or its folder (sdv-keystore): take only signed instructions"),
    ("config", "", "params file (empty: share/sdv/config/sdv.yaml)"),
    ("domain", "", "ROS_DOMAIN_ID of the graph (empty: the environment's)"),
    ("duration", "0", "shut down after this many seconds (0 = until Ctrl-C)"),
)


def _nodes(context, *args, **kwargs):
    from sdv_bench.graph import graph_nodes, node_overrides

    opt = {name: LaunchConfiguration(name).perform(context).strip() for name, _, _ in ARGUMENTS}
    number = lambda v: int(v) if v else None  # noqa: E731
    key = opt["operator_key"]
    if key and os.path.isdir(key):
        key = os.path.join(key, "operator.pub")
    overrides = node_overrides(
        family=opt["family"] or None,
        town_seed=number(opt["town_seed"]),
        episode_seed=number(opt["episode_seed"]),
        weather=opt["weather"] or None,
        npcs=number(opt["npcs"]),
        checkpoint=opt["checkpoint"] or None,
        viewer_port=number(opt["viewer_port"]),
        operator_public_key=os.path.abspath(key) if key else None,
    )
    config = opt["config"] or os.path.join(get_package_share_directory("sdv"), "config", "sdv.yaml")
    truth = lambda v: v.lower() in ("true", "1", "yes")  # noqa: E731
    actions = []
    if opt["domain"]:
        actions.append(SetEnvironmentVariable("ROS_DOMAIN_ID", opt["domain"]))
    for name in graph_nodes(opt["agent"], truth(opt["benchmark"]), truth(opt["viewer"])):
        actions.append(
            Node(package="sdv", executable=name, name=name, parameters=[config, overrides.get(name, {})], output="screen")
        )
    if opt["instruction"]:
        say = os.path.join(get_package_prefix("sdv"), "lib", "sdv", "sdv-say")
        cmd = [say, opt["instruction"]] + (["--key", os.path.dirname(os.path.abspath(key))] if key else [])
        actions.append(TimerAction(period=5.0, actions=[ExecuteProcess(cmd=cmd, output="screen")]))
    if float(opt["duration"] or 0) > 0:
        actions.append(TimerAction(period=float(opt["duration"]), actions=[Shutdown(reason="duration reached")]))
    return actions


def generate_launch_description() -> LaunchDescription:
    return LaunchDescription(
        [DeclareLaunchArgument(name, default_value=default, description=text) for name, default, text in ARGUMENTS]
        + [OpaqueFunction(function=_nodes)]
    )
