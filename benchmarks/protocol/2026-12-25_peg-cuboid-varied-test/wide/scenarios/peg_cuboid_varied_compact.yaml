task: peg_cuboid
random_seed: 7000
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
  - 0.463337272765146
  - -0.059383960428758986
  - 0.3459583547298677
  initial_tcp_rpy_deg:
  - 180.0
  - 0.0
  - 0.0
  initial_gripper_width: 0.085
  held_object: peg
  stiffness_low:
    position:
    - 800.0
    - 800.0
    - 800.0
    rotation:
    - 150.0
    - 150.0
    - 150.0
  stiffness_high:
    position:
    - 1200.0
    - 1200.0
    - 1200.0
    rotation:
    - 300.0
    - 300.0
    - 300.0
- name: r2
  active: true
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
  - 0.48524729837763436
  - 0.05540075844554064
  - 0.20407361774142285
  initial_tcp_rpy_deg:
  - 52.64405276059401
  - 90.0
  - -52.64405276059401
  initial_gripper_width: 0.085
  held_object: hole_block
  stiffness_low:
    position:
    - 200.0
    - 200.0
    - 200.0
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
  peg:
    model: peg/cuboid_peg.sdf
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
    - 0.06102913822784724
    grasp_rpy_deg:
    - 180.0
    - 0.0
    - 0.0
    grasp_width: 0.02
    grasp: friction
  hole_block:
    model: peg/cuboid_hole_block.sdf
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
    - -0.03131233600604466
    - 3.865191042472591e-19
    - -0.009617322105088939
    grasp_rpy_deg:
    - -90.0
    - 0.0
    - 90.0
    grasp_width: 0.06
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
- name: r2_wrist
  parent: r2.gripper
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
- name: front
  parent: world
  position:
  - 1.05
  - 0.0
  - 0.5
  target:
  - 0.5
  - 0.0
  - 0.2
  up:
  - 0.0
  - 0.0
  - 1.0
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
  damping_reference: twist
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
  kind: policy
  style: 0
  checkpoint: outputs/cand/peg_cuboid_varied_compact
  replan_steps: 8
  delay: 0.0
  ensemble: chunk
  ensemble_k: 0.01
  noise_seed: 7000
  init_noise_scale: null
  warm_start: null
  best_of: null
  latent_scale: 0.0
  num_threads: 1
  device: null
safety:
  enabled: true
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
  episode_duration: 10.0
  params: {}
  variation: {}
  variation_scale: 1.0
  text: ''
visualization:
  publish_period: 0.03125
  show_contacts: true
