# A small graph for the launcher and rig-stop tests: simulated rig, servo process, forcing generator.
launch:
  name: minimal
  use_sim_time: true
  motor_stop_timeout_s: 3.0
  stop_timeout_s: 6.0
  safe_stop:
    controller_host: 127.0.0.1
    controller_port: ${controller_port}
    pc_host: 127.0.0.1
    pc_port: ${bridge_port}
    key_file: ${key_file}
variables:
  rig_file: ${repo_root}/rigs/seed_rig.yaml
  controller_port: auto_port
  bridge_port: auto_port
  key_file: auto_key_file
  clock_mode: lockstep
  watchdog_timeout_s: 1.0
processes:
  - name: sim_rig
    module: gear_rattle_nodes.hardware.sim_controller
    args: [--rig, "${rig_file}", --listen, "127.0.0.1:${controller_port}", --peer, "127.0.0.1:${bridge_port}",
           --key-file, "${key_file}", --clock-mode, "${clock_mode}", --publish-clock, --clock-every, "20"]
    ros_args: false
    critical: true
    last: true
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
      use_sim_time: false
      controller_port: ${controller_port}
      local_port: ${bridge_port}
  pd_servo:
    ros__parameters:
      use_sim_time: false
      rig_file: ${rig_file}
      watchdog_timeout_s: ${watchdog_timeout_s}
  forcing_generator:
    ros__parameters:
      rig_file: ${rig_file}
      spinup_s: 2.0
