<?xml version="1.0" encoding="UTF-8"?>
<!--
  SROS2 access control for the ccpr_ros graph in namespace /ccpr (doc/hardware.md,
  "DDS security (SROS2)"): one enclave per node of the graph table
  (ccpr_ros/ros/graph.py, doc/design.md "Interfaces"), each node allowed to publish
  and subscribe exactly its topics and to answer its services; every node also has
  /rosout, /parameter_events, /diagnostics and its parameter services. Everything
  else is denied. For another namespace replace ns="/ccpr" and the enclave paths.
  The live view is read-only here: to let it send goals (ccpr_foxglove
  with its allow-goals option), add carrier_goal to its publish list.
-->
<policy version="0.2.0">
  <enclaves>
    <enclave path="/ccpr/sim_plant">  <!-- the simulated rig -->
      <profiles>
        <profile ns="/ccpr" node="sim_plant">
          <topics publish="ALLOW">
            <topic>joint_states</topic>
            <topic>cable_states</topic>
            <topic>carrier_position</topic>
            <topic>safety_state</topic>
            <topic>markers</topic>
            <topic>clock</topic>
            <topic>/tf</topic>
            <topic>/tf_static</topic>
            <topic>/rosout</topic>
            <topic>/parameter_events</topic>
            <topic>/diagnostics</topic>
          </topics>
          <topics subscribe="ALLOW">
            <topic>motor_commands</topic>
            <topic>disturbance</topic>
            <topic>/parameter_events</topic>
          </topics>
          <services reply="ALLOW">
            <service>~/enable</service>
            <service>~/reset_faults</service>
            <service>~/describe_parameters</service>
            <service>~/get_parameter_types</service>
            <service>~/get_parameters</service>
            <service>~/list_parameters</service>
            <service>~/set_parameters</service>
            <service>~/set_parameters_atomically</service>
            <service>~/get_type_description</service>
          </services>
        </profile>
      </profiles>
    </enclave>
    <enclave path="/ccpr/sim_can">  <!-- can_driver against emulated drives, in one process -->
      <profiles>
        <profile ns="/ccpr" node="sim_can">
          <topics publish="ALLOW">
            <topic>joint_states</topic>
            <topic>cable_states</topic>
            <topic>carrier_position</topic>
            <topic>safety_state</topic>
            <topic>markers</topic>
            <topic>clock</topic>
            <topic>/tf</topic>
            <topic>/tf_static</topic>
            <topic>/rosout</topic>
            <topic>/parameter_events</topic>
            <topic>/diagnostics</topic>
          </topics>
          <topics subscribe="ALLOW">
            <topic>motor_commands</topic>
            <topic>winch_setpoint</topic>
            <topic>disturbance</topic>
            <topic>/parameter_events</topic>
          </topics>
          <services reply="ALLOW">
            <service>~/enable</service>
            <service>~/reset_faults</service>
            <service>~/describe_parameters</service>
            <service>~/get_parameter_types</service>
            <service>~/get_parameters</service>
            <service>~/list_parameters</service>
            <service>~/set_parameters</service>
            <service>~/set_parameters_atomically</service>
            <service>~/get_type_description</service>
          </services>
        </profile>
      </profiles>
    </enclave>
    <enclave path="/ccpr/can_driver">  <!-- the real drives (a lifecycle node) -->
      <profiles>
        <profile ns="/ccpr" node="can_driver">
          <topics publish="ALLOW">
            <topic>joint_states</topic>
            <topic>cable_states</topic>
            <topic>carrier_position</topic>
            <topic>safety_state</topic>
            <topic>markers</topic>
            <topic>clock</topic>
            <topic>/tf</topic>
            <topic>/tf_static</topic>
            <topic>~/transition_event</topic>
            <topic>/rosout</topic>
            <topic>/parameter_events</topic>
            <topic>/diagnostics</topic>
          </topics>
          <topics subscribe="ALLOW">
            <topic>motor_commands</topic>
            <topic>winch_setpoint</topic>
            <topic>/parameter_events</topic>
          </topics>
          <services reply="ALLOW">
            <service>~/enable</service>
            <service>~/reset_faults</service>
            <service>~/set_home</service>
            <service>~/change_state</service>
            <service>~/get_state</service>
            <service>~/get_available_states</service>
            <service>~/get_available_transitions</service>
            <service>~/get_transition_graph</service>
            <service>~/describe_parameters</service>
            <service>~/get_parameter_types</service>
            <service>~/get_parameters</service>
            <service>~/list_parameters</service>
            <service>~/set_parameters</service>
            <service>~/set_parameters_atomically</service>
            <service>~/get_type_description</service>
          </services>
        </profile>
      </profiles>
    </enclave>
    <enclave path="/ccpr/pd_controller">  <!-- eq. 20 -->
      <profiles>
        <profile ns="/ccpr" node="pd_controller">
          <topics publish="ALLOW">
            <topic>motor_commands</topic>
            <topic>/rosout</topic>
            <topic>/parameter_events</topic>
            <topic>/diagnostics</topic>
          </topics>
          <topics subscribe="ALLOW">
            <topic>winch_setpoint</topic>
            <topic>joint_states</topic>
            <topic>clock</topic>
            <topic>/parameter_events</topic>
          </topics>
          <services reply="ALLOW">
            <service>~/describe_parameters</service>
            <service>~/get_parameter_types</service>
            <service>~/get_parameters</service>
            <service>~/list_parameters</service>
            <service>~/set_parameters</service>
            <service>~/set_parameters_atomically</service>
            <service>~/get_type_description</service>
          </services>
        </profile>
      </profiles>
    </enclave>
    <enclave path="/ccpr/inverse_kinematics">
      <profiles>
        <profile ns="/ccpr" node="inverse_kinematics">
          <topics publish="ALLOW">
            <topic>winch_setpoint</topic>
            <topic>/rosout</topic>
            <topic>/parameter_events</topic>
            <topic>/diagnostics</topic>
          </topics>
          <topics subscribe="ALLOW">
            <topic>carrier_setpoint</topic>
            <topic>carrier_position</topic>
            <topic>clock</topic>
            <topic>/parameter_events</topic>
          </topics>
          <services reply="ALLOW">
            <service>~/describe_parameters</service>
            <service>~/get_parameter_types</service>
            <service>~/get_parameters</service>
            <service>~/list_parameters</service>
            <service>~/set_parameters</service>
            <service>~/set_parameters_atomically</service>
            <service>~/get_type_description</service>
          </services>
        </profile>
      </profiles>
    </enclave>
    <enclave path="/ccpr/trajectory_generator">
      <profiles>
        <profile ns="/ccpr" node="trajectory_generator">
          <topics publish="ALLOW">
            <topic>carrier_setpoint</topic>
            <topic>planned_path</topic>
            <topic>~/goal_status</topic>
            <topic>/rosout</topic>
            <topic>/parameter_events</topic>
            <topic>/diagnostics</topic>
          </topics>
          <topics subscribe="ALLOW">
            <topic>carrier_goal</topic>
            <topic>cmd_vel</topic>
            <topic>carrier_path</topic>
            <topic>carrier_position</topic>
            <topic>joint_states</topic>
            <topic>safety_state</topic>
            <topic>clock</topic>
            <topic>/parameter_events</topic>
          </topics>
          <services reply="ALLOW">
            <service>~/stop</service>
            <service>~/describe_parameters</service>
            <service>~/get_parameter_types</service>
            <service>~/get_parameters</service>
            <service>~/list_parameters</service>
            <service>~/set_parameters</service>
            <service>~/set_parameters_atomically</service>
            <service>~/get_type_description</service>
          </services>
        </profile>
      </profiles>
    </enclave>
    <enclave path="/ccpr/look_at">
      <profiles>
        <profile ns="/ccpr" node="look_at">
          <topics publish="ALLOW">
            <topic>camera_head</topic>
            <topic>/tf</topic>
            <topic>/rosout</topic>
            <topic>/parameter_events</topic>
            <topic>/diagnostics</topic>
          </topics>
          <topics subscribe="ALLOW">
            <topic>camera_target</topic>
            <topic>carrier_position</topic>
            <topic>clock</topic>
            <topic>/parameter_events</topic>
          </topics>
          <services reply="ALLOW">
            <service>~/describe_parameters</service>
            <service>~/get_parameter_types</service>
            <service>~/get_parameters</service>
            <service>~/list_parameters</service>
            <service>~/set_parameters</service>
            <service>~/set_parameters_atomically</service>
            <service>~/get_type_description</service>
          </services>
        </profile>
      </profiles>
    </enclave>
    <enclave path="/ccpr/teleop_joy">
      <profiles>
        <profile ns="/ccpr" node="teleop_joy">
          <topics publish="ALLOW">
            <topic>cmd_vel</topic>
            <topic>/rosout</topic>
            <topic>/parameter_events</topic>
            <topic>/diagnostics</topic>
          </topics>
          <topics subscribe="ALLOW">
            <topic>joy</topic>
            <topic>clock</topic>
            <topic>/parameter_events</topic>
          </topics>
          <services reply="ALLOW">
            <service>~/describe_parameters</service>
            <service>~/get_parameter_types</service>
            <service>~/get_parameters</service>
            <service>~/list_parameters</service>
            <service>~/set_parameters</service>
            <service>~/set_parameters_atomically</service>
            <service>~/get_type_description</service>
          </services>
        </profile>
      </profiles>
    </enclave>
    <enclave path="/ccpr/operator">  <!-- ccpr_goto, ccpr_ctl, ccpr_replay: commands and services, no loop topic -->
      <profiles>
        <profile ns="/ccpr" node="ccpr_goto">
          <topics publish="ALLOW">
            <topic>carrier_goal</topic>
            <topic>/rosout</topic>
            <topic>/parameter_events</topic>
            <topic>/diagnostics</topic>
          </topics>
          <topics subscribe="ALLOW">
            <topic>trajectory_generator/goal_status</topic>
            <topic>/diagnostics</topic>
            <topic>carrier_position</topic>
            <topic>/parameter_events</topic>
          </topics>
          <services reply="ALLOW">
            <service>~/describe_parameters</service>
            <service>~/get_parameter_types</service>
            <service>~/get_parameters</service>
            <service>~/list_parameters</service>
            <service>~/set_parameters</service>
            <service>~/set_parameters_atomically</service>
            <service>~/get_type_description</service>
          </services>
        </profile>
        <profile ns="/ccpr" node="ccpr_ctl">
          <topics publish="ALLOW">
            <topic>/rosout</topic>
            <topic>/parameter_events</topic>
            <topic>/diagnostics</topic>
          </topics>
          <topics subscribe="ALLOW">
            <topic>safety_state</topic>
            <topic>trajectory_generator/goal_status</topic>
            <topic>/diagnostics</topic>
            <topic>/parameter_events</topic>
          </topics>
          <services reply="ALLOW">
            <service>~/describe_parameters</service>
            <service>~/get_parameter_types</service>
            <service>~/get_parameters</service>
            <service>~/list_parameters</service>
            <service>~/set_parameters</service>
            <service>~/set_parameters_atomically</service>
            <service>~/get_type_description</service>
          </services>
          <services request="ALLOW">
            <service>sim_plant/enable</service>
            <service>sim_plant/reset_faults</service>
            <service>sim_can/enable</service>
            <service>sim_can/reset_faults</service>
            <service>can_driver/enable</service>
            <service>can_driver/reset_faults</service>
            <service>can_driver/set_home</service>
            <service>can_driver/change_state</service>
            <service>can_driver/get_state</service>
            <service>trajectory_generator/stop</service>
          </services>
        </profile>
        <profile ns="/ccpr" node="ccpr_replay">
          <topics publish="ALLOW">
            <topic>carrier_goal</topic>
            <topic>carrier_path</topic>
            <topic>cmd_vel</topic>
            <topic>camera_target</topic>
            <topic>/rosout</topic>
            <topic>/parameter_events</topic>
            <topic>/diagnostics</topic>
          </topics>
          <topics subscribe="ALLOW">
            <topic>/diagnostics</topic>
            <topic>clock</topic>
            <topic>/parameter_events</topic>
          </topics>
          <services reply="ALLOW">
            <service>~/describe_parameters</service>
            <service>~/get_parameter_types</service>
            <service>~/get_parameters</service>
            <service>~/list_parameters</service>
            <service>~/set_parameters</service>
            <service>~/set_parameters_atomically</service>
            <service>~/get_type_description</service>
          </services>
        </profile>
      </profiles>
    </enclave>
    <enclave path="/ccpr/ccpr_bringup">  <!-- the bringup: configures and activates can_driver -->
      <profiles>
        <profile ns="/ccpr" node="ccpr_bringup">
          <topics publish="ALLOW">
            <topic>/rosout</topic>
            <topic>/parameter_events</topic>
            <topic>/diagnostics</topic>
          </topics>
          <topics subscribe="ALLOW">
            <topic>/diagnostics</topic>
            <topic>safety_state</topic>
            <topic>/parameter_events</topic>
          </topics>
          <services reply="ALLOW">
            <service>~/describe_parameters</service>
            <service>~/get_parameter_types</service>
            <service>~/get_parameters</service>
            <service>~/list_parameters</service>
            <service>~/set_parameters</service>
            <service>~/set_parameters_atomically</service>
            <service>~/get_type_description</service>
          </services>
          <services request="ALLOW">
            <service>can_driver/change_state</service>
            <service>can_driver/get_state</service>
          </services>
        </profile>
      </profiles>
    </enclave>
    <enclave path="/ccpr/ccpr_foxglove">  <!-- the live view: reads the graph; read-only (see the comment) -->
      <profiles>
        <profile ns="/ccpr" node="ccpr_foxglove">
          <topics publish="ALLOW">
            <topic>/rosout</topic>
            <topic>/parameter_events</topic>
            <topic>/diagnostics</topic>
          </topics>
          <topics subscribe="ALLOW">
            <topic>carrier_goal</topic>
            <topic>cmd_vel</topic>
            <topic>carrier_path</topic>
            <topic>camera_target</topic>
            <topic>camera_head</topic>
            <topic>joy</topic>
            <topic>/tf</topic>
            <topic>/tf_static</topic>
            <topic>carrier_setpoint</topic>
            <topic>winch_setpoint</topic>
            <topic>motor_commands</topic>
            <topic>joint_states</topic>
            <topic>cable_states</topic>
            <topic>carrier_position</topic>
            <topic>disturbance</topic>
            <topic>safety_state</topic>
            <topic>planned_path</topic>
            <topic>markers</topic>
            <topic>/diagnostics</topic>
            <topic>clock</topic>
            <topic>trajectory_generator/goal_status</topic>
            <topic>/parameter_events</topic>
          </topics>
          <services reply="ALLOW">
            <service>~/describe_parameters</service>
            <service>~/get_parameter_types</service>
            <service>~/get_parameters</service>
            <service>~/list_parameters</service>
            <service>~/set_parameters</service>
            <service>~/set_parameters_atomically</service>
            <service>~/get_type_description</service>
          </services>
        </profile>
      </profiles>
    </enclave>
    <enclave path="/ccpr/recorder">  <!-- ccpr_record, the recorder of ccpr_bringup: reads the graph -->
      <profiles>
        <profile ns="/ccpr" node="ccpr_recorder">
          <topics publish="ALLOW">
            <topic>/rosout</topic>
            <topic>/parameter_events</topic>
            <topic>/diagnostics</topic>
          </topics>
          <topics subscribe="ALLOW">
            <topic>carrier_goal</topic>
            <topic>cmd_vel</topic>
            <topic>carrier_path</topic>
            <topic>camera_target</topic>
            <topic>camera_head</topic>
            <topic>joy</topic>
            <topic>/tf</topic>
            <topic>/tf_static</topic>
            <topic>carrier_setpoint</topic>
            <topic>winch_setpoint</topic>
            <topic>motor_commands</topic>
            <topic>joint_states</topic>
            <topic>cable_states</topic>
            <topic>carrier_position</topic>
            <topic>disturbance</topic>
            <topic>safety_state</topic>
            <topic>planned_path</topic>
            <topic>markers</topic>
            <topic>/diagnostics</topic>
            <topic>clock</topic>
            <topic>trajectory_generator/goal_status</topic>
            <topic>/parameter_events</topic>
          </topics>
          <services reply="ALLOW">
            <service>~/describe_parameters</service>
            <service>~/get_parameter_types</service>
            <service>~/get_parameters</service>
            <service>~/list_parameters</service>
            <service>~/set_parameters</service>
            <service>~/set_parameters_atomically</service>
            <service>~/get_type_description</service>
          </services>
        </profile>
      </profiles>
    </enclave>
  </enclaves>
</policy>
