"""Launch the decision module: SUMO bridge (optional), decider, safety gate. Needs a full ROS 2 install.

    ros2 launch scene_decider scene_decider.launch.py
    ros2 launch scene_decider scene_decider.launch.py mode:=realtime n_vehicles:=90 seed:=3
    ros2 launch scene_decider scene_decider.launch.py with_bridge:=false use_sim_time:=false \
        vehicles_topic:=/perception/vehicles lanes_topic:=/perception/lanes \
        signs_topic:=/perception/signs ego_topic:=/localization/ego command_topic:=/vehicle/lane_change

Parameters come from config/*.param.yaml of the installed package; the arguments below override
the few that are usually changed. The same wiring as ``closed_loop`` (scene_decider/nodes/closed_loop.py):
the bridge starts the simulation once decider and gate subscribe (``wait_for_nodes``). The nodes run
with the Fast DDS profile config/fastdds_localhost.xml (fast discovery), unless
FASTRTPS_DEFAULT_PROFILES_FILE is already set or ``fastdds_profile:=...`` names another file.
"""
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, OpaqueFunction, SetEnvironmentVariable
from launch.conditions import IfCondition
from launch.substitutions import EnvironmentVariable, LaunchConfiguration, PathJoinSubstitution
from launch_ros.actions import Node
from launch_ros.parameter_descriptions import ParameterValue
from launch_ros.substitutions import FindPackageShare

INPUTS = ("vehicles", "lanes", "signs", "ego")


def decider_policy(scenario: str, policy_path: str) -> str:
    """The decider's policy: ``policy_path``, or if empty the scenario's shipped one (as ``closed_loop`` picks)."""
    from scene_decider.deployed_policy import SCENARIO_POLICIES, shipped_policy

    if policy_path:
        return policy_path
    if scenario not in SCENARIO_POLICIES:
        raise ValueError(f"launch argument scenario must be one of {', '.join(SCENARIO_POLICIES)}, got {scenario!r}")
    return str(shipped_policy(SCENARIO_POLICIES[scenario]))


def generate_launch_description() -> LaunchDescription:
    config = PathJoinSubstitution([FindPackageShare("scene_decider"), "config"])
    arg = LaunchConfiguration
    use_sim_time = ParameterValue(arg("use_sim_time"), value_type=bool)
    declared = [
        DeclareLaunchArgument("with_bridge", default_value="true", description="start the SUMO bridge"),
        DeclareLaunchArgument("use_sim_time", default_value="true",
                              description="decider and gate follow /clock (true with the SUMO bridge)"),
        DeclareLaunchArgument("scenario", default_value="fast_lanes", description="fast_lanes or highway"),
        DeclareLaunchArgument("n_vehicles", default_value="60", description="traffic vehicles"),
        DeclareLaunchArgument("seed", default_value="0", description="scenario seed"),
        DeclareLaunchArgument("mode", default_value="realtime", description="bridge mode: realtime or sync"),
        DeclareLaunchArgument("policy_path", default_value="",
                              description="policy directory; empty: the scenario's shipped policy (DeepScene-Q "
                                          "for fast_lanes, Graph-Q for highway, as closed_loop)"),
        *[DeclareLaunchArgument(f"{t}_topic", default_value=f"/sumo_bridge/output/{t}",
                                description=f"{t} input of decider and gate") for t in INPUTS],
        DeclareLaunchArgument("command_topic", default_value="/safety_gate/output/command",
                              description="where the gated command goes (the bridge listens here)"),
        DeclareLaunchArgument("fastdds_profile", default_value=EnvironmentVariable(
                                  "FASTRTPS_DEFAULT_PROFILES_FILE",
                                  default_value=PathJoinSubstitution([config, "fastdds_localhost.xml"])),
                              description="Fast DDS profile of the nodes (default: the package's fast-discovery one)"),
    ]
    dds_profile = SetEnvironmentVariable("FASTRTPS_DEFAULT_PROFILES_FILE", arg("fastdds_profile"))
    inputs = [(f"~/input/{t}", arg(f"{t}_topic")) for t in INPUTS]
    bridge = Node(
        package="scene_decider", executable="sumo_bridge", name="sumo_bridge", output="screen",
        condition=IfCondition(arg("with_bridge")),
        parameters=[PathJoinSubstitution([config, "sumo_bridge.param.yaml"]),
                    {"scenario": arg("scenario"),
                     "n_vehicles": ParameterValue(arg("n_vehicles"), value_type=int),
                     "seed": ParameterValue(arg("seed"), value_type=int),
                     "mode": arg("mode"), "wait_for_nodes": "decider,safety_gate"}],
        remappings=[("~/input/command", arg("command_topic"))],
    )

    def decider(context):
        policy = decider_policy(arg("scenario").perform(context), arg("policy_path").perform(context))
        return [Node(
            package="scene_decider", executable="decider", name="decider", output="screen",
            parameters=[PathJoinSubstitution([config, "decider.param.yaml"]),
                        {"policy_path": policy, "autostart": True, "use_sim_time": use_sim_time}],
            remappings=inputs,
        )]

    gate = Node(
        package="scene_decider", executable="safety_gate", name="safety_gate", output="screen",
        parameters=[PathJoinSubstitution([config, "safety_gate.param.yaml"]), {"use_sim_time": use_sim_time}],
        remappings=[*inputs, ("~/input/proposal", "/decider/output/proposal"),
                    ("~/output/command", arg("command_topic"))],
    )
    return LaunchDescription([*declared, dds_profile, bridge, OpaqueFunction(function=decider), gate])
