"""One cylinder's graph: ``ros2 launch pneumatic_control pneumatic.launch.py [arg:=value ...]``.

Arguments: ``case`` (sim, 1-4, ident), ``controller`` (bsmc, pid; default: the case's, pid for ident;
given as the controller node's own entry, config/launch_controller.yaml, so that it outranks the
case file's), ``namespace`` (of the whole graph),
``lockstep`` (simulated time: the plant publishes /clock and waits for each command; the other
nodes on use_sim_time; the plant and each node's first sample wait for the readers that take
them, as ``pneumatic run --lockstep`` does), ``composed`` (default true: the four nodes in one graph_node process;
false: one process per node), ``params_file``
(default: the case's file in share/pneumatic_control/config), ``rt_priority`` (SCHED_FIFO priority 1-99
of every node process, with mlockall; 0 = the normal scheduler; needs root or CAP_SYS_NICE, else
each node warns once and runs normally) and ``cpu_affinity`` (CPUs of every node process: 0, 0,1,
0-1; '' = all). Needs launch and launch_ros (a ROS 2
Jazzy install); without them, ``pneumatic run`` starts the same graph.
"""
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument
from launch.conditions import IfCondition, UnlessCondition
from launch.substitutions import (AllSubstitution, EqualsSubstitution, IfElseSubstitution, LaunchConfiguration,
                                  PathJoinSubstitution)
from launch_ros.actions import Node
from launch_ros.parameter_descriptions import ParameterFile, ParameterValue
from launch_ros.substitutions import FindPackageShare

PACKAGE = "pneumatic_control"
#: The separate executables (each also has its own parameters, below).
NODES = ("plant_node", "eso_node", "reference_node", "controller_node")


def _in_lockstep(count: str | IfElseSubstitution) -> ParameterValue:
    """``count`` readers (an integer) in lockstep, else 0."""
    return ParameterValue(IfElseSubstitution(LaunchConfiguration("lockstep"), count, "0"), value_type=int)


def generate_launch_description() -> LaunchDescription:
    case, lockstep = LaunchConfiguration("case"), LaunchConfiguration("lockstep")
    sim_time = ParameterValue(lockstep, value_type=bool)
    controller = LaunchConfiguration("controller")
    bsmc = EqualsSubstitution(controller, "bsmc")
    shared = {"case": ParameterValue(case, value_type=str),  # (rt_priority, cpu_affinity: declared by run_node)
              "rt_priority": ParameterValue(LaunchConfiguration("rt_priority"), value_type=int),
              "cpu_affinity": ParameterValue(LaunchConfiguration("cpu_affinity"), value_type=str)}
    # In lockstep a reader matched after sample 0 never gets it (the subscriptions are volatile) and
    # the plant would wait out its timeout for that command: the plant starts once the observer,
    # reference and controller read its measurement, and each of those holds its first sample
    # (at most 4 s) until the node that takes it reads it (as `pneumatic run --lockstep` does).
    extra = {
        "plant_node": {"clock": IfElseSubstitution(lockstep, "lockstep", "realtime"),
                       "wait_for_subscribers": _in_lockstep("3")},
        "eso_node": {"use_sim_time": sim_time,
                     "first_sample_subscribers": _in_lockstep(IfElseSubstitution(bsmc, "1", "0"))},
        "reference_node": {"use_sim_time": sim_time, "first_sample_subscribers": _in_lockstep("1")},
        "controller_node": {"use_sim_time": sim_time, "exact_reference": sim_time,
                            "first_sample_subscribers": _in_lockstep("1")},
    }
    # the case's params file, then the control law as the controller node's own entry (a dict's
    # '/**' entry would lose to the case file's '/**/controller_node' one: config/launch_controller.yaml)
    share = FindPackageShare(PACKAGE)
    files = [LaunchConfiguration("params_file"),
             ParameterFile(PathJoinSubstitution([share, "config", "launch_controller.yaml"]), allow_substs=True)]
    # graph_node: one process, so one set for all four (it keeps the plant off use_sim_time); its
    # readers are in the process: the first samples wait under the BSMC (each of the three outputs
    # has a reader), not under the PID (no reader of the estimate: the observer would wait 4 s)
    composed_params = {k: v for d in (shared, *extra.values()) for k, v in d.items()}
    composed_params["first_sample_subscribers"] = ParameterValue(
        IfElseSubstitution(AllSubstitution(lockstep, bsmc), "1", "0"), value_type=int)
    args = [
        DeclareLaunchArgument("case", default_value="1", choices=["sim", "1", "2", "3", "4", "ident"],
                              description="scenario whose plant, reference and gains are used"),
        DeclareLaunchArgument("controller", choices=["bsmc", "pid"],
                              default_value=IfElseSubstitution(EqualsSubstitution(case, "ident"), "pid", "bsmc"),
                              description="control law (default: the case's, pid for ident, else bsmc)"),
        DeclareLaunchArgument("namespace", default_value="", description="namespace of the graph"),
        DeclareLaunchArgument("lockstep", default_value="false", choices=["true", "false"],
                              description="run on simulated time (plant clock:=lockstep, /clock)"),
        DeclareLaunchArgument("composed", default_value="true", choices=["true", "false"],
                              description="the four nodes in one graph_node process (default; false: "
                                          "one process per node)"),
        DeclareLaunchArgument("rt_priority", default_value="0",
                              description="SCHED_FIFO priority 1-99 of every node process, with mlockall "
                                          "(0 = the normal scheduler; needs root or CAP_SYS_NICE, else a "
                                          "warning and the normal scheduler)"),
        DeclareLaunchArgument("cpu_affinity", default_value="",
                              description="CPUs every node process runs on, e.g. 0, 0,1 or 0-1 ('' = all)"),
        DeclareLaunchArgument("params_file", description="parameters of every node (/**/<node> keys)",
                              default_value=[PathJoinSubstitution([FindPackageShare(PACKAGE), "config", "case_"]),
                                             case, ".yaml"]),
    ]
    separate = [Node(package=PACKAGE, executable=name, namespace=LaunchConfiguration("namespace"),
                     parameters=[*files, {**shared, **extra[name]}], output="screen",
                     condition=UnlessCondition(LaunchConfiguration("composed")))
                for name in NODES]
    composed = Node(package=PACKAGE, executable="graph_node", namespace=LaunchConfiguration("namespace"),
                    parameters=[*files, composed_params], output="screen",
                    condition=IfCondition(LaunchConfiguration("composed")))
    return LaunchDescription([*args, *separate, composed])
