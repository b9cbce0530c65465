# The servo process and the forcing generator under the launcher, the rig controller OUTSIDE it (as a
# real rig's is): the supervisor tests kill the launcher and watch what the controller applies.
# controller_port is where the bridge sends (the wire tap of the tests), bridge_port the bridge's own,
# key_file the GRIO key the controller was started with.
launch:
  name: supervised
  use_sim_time: false
  motor_stop_timeout_s: 6.0
  stop_timeout_s: 6.0
  safe_stop:
    controller_host: 127.0.0.1
    controller_port: ${controller_port}
    pc_host: 127.0.0.1
    pc_port: ${bridge_port}
    key_file: ${key_file}
variables:
  rig_file: ${repo_root}/rigs/seed_rig.yaml
  controller_port: "0"
  bridge_port: "0"
  key_file: required            # the GRIO key file shared with the controller (the test's)
  stamp_source: hardware        # lockstep: hardware (= /clock); real time: synced
  sim_time: true                # the forcing generator on /clock (lockstep) or the wall clock (real time)
  watchdog_timeout_s: 1.0       # lockstep 1 s; real time 0.05 (a loaded 2-core machine)
processes:
  - name: servo
    module: gear_rattle_nodes.servo_process
    nodes: [encoder_bridge, pd_servo]
    critical: true
    motor: true
    env: {GRIO_KEY_FILE: "${key_file}"}
  - name: forcing
    module: gear_rattle_nodes.forcing_generator
    nodes: [forcing_generator]
    critical: true
parameters:
  encoder_bridge:
    ros__parameters:
      controller_port: ${controller_port}
      local_port: ${bridge_port}
      stamp_source: ${stamp_source}
  pd_servo:
    ros__parameters:
      rig_file: ${rig_file}
      watchdog_timeout_s: ${watchdog_timeout_s}
  forcing_generator:
    ros__parameters:
      use_sim_time: ${sim_time}
      rig_file: ${rig_file}
      spinup_s: 2.0
      start_delay_s: 1.0
