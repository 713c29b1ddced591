# diagnostic_aggregator analyzers for the ccpr graph: /diagnostics grouped by part of the rig
# for rqt_robot_monitor, Foxglove's diagnostics panels or anything reading /diagnostics_agg.
#
#   ros2 run diagnostic_aggregator aggregator_node --ros-args \
#       --params-file install/ccpr_ros/share/ccpr_ros/config/diagnostic_aggregator.yaml
#
# The nodes name their statuses as diagnostic_updater does, '<namespace>/<node>: <task>'
# (e.g. 'ccpr/sim_plant: safety'), so the patterns below match a graph in any
# namespace; two graphs in two namespaces show up as separate items. hardware_id names the
# device: 'CANopen node <id> on <channel>' for a drive, '<model> plant model' for sim_plant, the
# node's fully qualified name for the software-only statuses.
# GenericAnalyzer's regex must match the whole name (std::regex_match).
analyzers:                                   # the node name of diagnostic_aggregator's aggregator_node
  ros__parameters:
    path: CCPR                               # root of every aggregated name (/CCPR/...)
    planning:
      type: diagnostic_aggregator/GenericAnalyzer
      path: Planning                         # reference, goals, setpoints
      regex: ['(.*/)?(trajectory_generator|inverse_kinematics): .*']
    control:
      type: diagnostic_aggregator/GenericAnalyzer
      path: Control                          # control loop, saturation of each winch
      regex: ['(.*/)?pd_controller: .*']
    rig:
      type: diagnostic_aggregator/AnalyzerGroup
      path: Rig
      analyzers:
        plant:
          type: diagnostic_aggregator/GenericAnalyzer
          path: Simulated plant              # simulation, safety supervisor, command source, ropes
          regex: ['(.*/)?sim_plant: .*']
        bus:
          type: diagnostic_aggregator/GenericAnalyzer
          path: CAN bus                      # bus state and load, the safety supervisor, command source, homing
          regex: ['(.*/)?(can_driver|sim_can): (CAN bus|safety|command source|homing)']
        drives:
          type: diagnostic_aggregator/GenericAnalyzer
          path: Drives                       # one item per drive: CiA 402 state, faults, heartbeat
          regex: ['(.*/)?(can_driver|sim_can): drive [0-9]+ .*']
          timeout: 5.0                       # [s] a drive status older than this shows STALE
