task: eraser
random_seed: 2000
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
  - 0.4847238020310508
  - -0.17672509856711335
  - 0.06378709459328827
  initial_tcp_rpy_deg:
  - 180.0
  - 0.0
  - 90.0
  initial_gripper_width: 0.085
  held_object: eraser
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
objects:
  notepad:
    model: eraser/notepad.sdf
    mounting: fixed
    position:
    - 0.5117640645085288
    - -0.17614644410036343
    - 0.0
    rpy_deg:
    - 0.0
    - -0.0
    - 8.251517944673093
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
  eraser:
    model: eraser/eraser.sdf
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
    - 0.0145
    grasp_rpy_deg:
    - 180.0
    - 0.0
    - 0.0
    grasp_width: 0.02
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
- name: front
  parent: world
  position:
  - 0.62
  - -0.43
  - 0.3
  target:
  - 0.5
  - -0.2
  - 0.0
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
  checkpoint: models/candidates/eraser_varied_compact
  replan_steps: 42
  delay: 0.0
  ensemble: chunk
  ensemble_k: 0.01
  noise_seed: 2000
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
  max_approach_speed: 0.01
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
  episode_duration: 40.0
  params:
    text_width: 0.14666666666666667
    text_center_x: -0.013879393447197038
    text_center_y: -0.015534041326346216
    text_stroke_width: 0.004515913781557541
    text_darkness: 0.7986314681167183
  variation: {}
  variation_scale: 1.0
  text: XSMK
visualization:
  publish_period: 0.03125
  show_contacts: true
