task: grinding
random_seed: 0
plant:
  time_step: 0.002
  contact_model: hydroelastic_with_fallback
  discrete_contact_approximation: lagged
  gravity:
  - 0.0
  - 0.0
  - -9.81
arms:
- name: r1
  active: true
  base_position:
  - 0.0
  - -0.35
  - 0.0
  base_rpy_deg:
  - 0.0
  - 0.0
  - 0.0
  seed_q:
  - 3.1416
  - -1.57
  - 1.57
  - -1.57
  - -1.57
  - 0.0
  initial_tcp_position:
  - 0.5
  - -0.25
  - 0.185
  initial_tcp_rpy_deg:
  - 180.0
  - 0.0
  - 0.0
  initial_gripper_width: 0.085
  held_object: pestle
  stiffness_low:
    position:
    - 300.0
    - 300.0
    - 300.0
    rotation:
    - 100.0
    - 100.0
    - 100.0
  stiffness_high:
    position:
    - 800.0
    - 800.0
    - 800.0
    rotation:
    - 150.0
    - 150.0
    - 150.0
- name: r2
  active: false
  base_position:
  - 0.0
  - 0.35
  - 0.0
  base_rpy_deg:
  - 0.0
  - 0.0
  - 0.0
  seed_q:
  - 3.1416
  - -1.57
  - 1.57
  - -1.57
  - -1.57
  - 0.0
  initial_tcp_position:
  - 0.1
  - 0.45
  - 0.45
  initial_tcp_rpy_deg:
  - 180.0
  - 0.0
  - 0.0
  initial_gripper_width: 0.085
  held_object: ''
  stiffness_low:
    position:
    - 300.0
    - 300.0
    - 300.0
    rotation:
    - 100.0
    - 100.0
    - 100.0
  stiffness_high:
    position:
    - 800.0
    - 800.0
    - 800.0
    rotation:
    - 150.0
    - 150.0
    - 150.0
objects:
  mortar:
    model: grinding/mortar.sdf
    mounting: fixed
    position:
    - 0.5
    - -0.25
    - 0.0
    rpy_deg:
    - 0.0
    - 0.0
    - 0.0
    grasp_position:
    - 0.0
    - 0.0
    - 0.0
    grasp_rpy_deg:
    - 0.0
    - 0.0
    - 0.0
    grasp_width: 0.02
    grasp: friction
  pestle:
    model: grinding/pestle.sdf
    mounting: free
    position:
    - 0.0
    - 0.0
    - 0.0
    rpy_deg:
    - 0.0
    - 0.0
    - 0.0
    grasp_position:
    - 0.0
    - 0.0
    - 0.085
    grasp_rpy_deg:
    - 180.0
    - 0.0
    - 0.0
    grasp_width: 0.024
    grasp: weld
cameras:
- name: r1_wrist
  parent: r1.gripper
  position:
  - 0.1
  - 0.0
  - 0.07
  target:
  - 0.0
  - 0.0
  - 0.28
  up:
  - 1.0
  - 0.0
  - 0.0
  width: 96
  height: 96
  fov_y_deg: 58.0
  clipping_near: 0.01
  clipping_far: 5.0
  fps: 30.0
wrench_sensor:
  compensate_gripper_weight: true
  force_noise_std: 0.0
  torque_noise_std: 0.0
  force_bias:
  - 0.0
  - 0.0
  - 0.0
  torque_bias:
  - 0.0
  - 0.0
  - 0.0
  noise_period: 0.001
  tare: true
  tare_duration: 0.1
  force_drift_rate: 0.0
controller:
  period: 0.001
  action_rate: 30.0
  min_translational_stiffness: 50.0
  max_translational_stiffness: 2000.0
  min_rotational_stiffness: 10.0
  max_rotational_stiffness: 400.0
  stiffness_rate_limit: 8.0
  damping_ratio: 1.0
  damping_reference: error
  max_target_speed: 0.5
  max_target_angular_speed: 2.0
  target_twist_time_constant: 0.05
  inertia_refresh_steps: 5
  max_force: 60.0
  max_torque: 10.0
  nullspace_stiffness: 10.0
  nullspace_damping: 2.0
  hold_kp: 400.0
  hold_kd: 40.0
  gripper_force_limit: 40.0
driver:
  kind: hold
  style: 0
  checkpoint: ''
  replan_steps: null
  delay: 0.0
  ensemble: null
  ensemble_k: null
  noise_seed: 0
  init_noise_scale: null
  warm_start: null
  best_of: null
  latent_scale: null
  num_threads: 1
  device: null
safety:
  enabled: null
  max_target_speed: 4.0
  max_target_angular_speed: 3.0
  joint_limit_margin: 0.15
  max_contact_force: 100.0
  backoff_duration: 0.3
  max_approach_speed: .inf
  approach_contact_force: 3.0
faults:
  wrench_noise: 0.0
  torque_noise: 0.0
  wrench_bias: 0.0
  wrench_drift: 0.0
  frame_drop: 0.0
  freeze_at: -1.0
  freeze_duration: .inf
  delay: 0.0
  jitter: 0.0
  nan_chunks: 0.0
  garbage_chunks: 0.0
task_config:
  episode_duration: 80.0
  params: {}
  variation: {}
  variation_scale: 1.0
  text: ''
visualization:
  publish_period: 0.03125
  show_contacts: true
