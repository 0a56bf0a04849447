# Parameters of the trms_afc nodes with their defaults (the schemas in
# trms_afc/schema/). GENERATED: python -m trms_afc.schema.parameters --yaml
# Load with: --ros-args --params-file config/trms_afc.yaml
/**/trms_driver:
  ros__parameters:
    backend: 'sim'  # sim / serial / comedi
    rate_hz: 500.0  # [10, 2000]
    loop_priority: 0  # [0, 99]
    plant_dt: 0.001  # [0.0001, 0.01]
    plant_preset: 'paper'  # paper / manual
    plant_file: ''
    u_limit: 2.5  # [0.1, 24]
    seed: 0  # [0, 2147483647]
    max_catch_up: 0.1  # [0.001, 5]
    command_timeout: 0.1  # [0.005, 10]
    slew_rate: 100.0  # [1, 100000]
    soft_limits:
      pitch_min: -1.0  # [-6.28319, -0.01]
      pitch_max: 1.0  # [0.01, 6.28319]
      yaw_min: -2.8  # [-6.28319, -0.01]
      yaw_max: 2.8  # [0.01, 6.28319]
    fault:
      max_rate: 10.0  # [0.1, 1000]
      jump_margin: 0.05  # [0, 1]
      frozen_time: 1.0  # [0, 60]
      frozen_min_voltage: 0.5  # [0, 24]
      stale_time: 0.1  # [0, 10]
    disturbance_rate_hz: 50.0  # [1, 500]
    sensing:
      ideal: false
      counts_per_rev: 4096  # [16, 16777216]
      noise_std: 0.0003  # [0, 0.1]
      velocity_cutoff_hz: 25.0  # [0.1, 1000]
    wind:
      mean_speed: 3.8  # [0, 10]
      turbulence_intensity: 0.65  # [0, 3]
      direction_deg: 45.0  # [-360, 360]
      height: 1.0  # [0.05, 100]
      ramp_time: 2.0  # [0, 60]
    gust:
      speed: 1.5  # [0, 10]
      length: 2.0  # [0.05, 50]
    jerk:
      pitch_torque: 0.15  # [-1, 1]
      yaw_torque: 0.08  # [-1, 1]
      duration: 0.2  # [0.01, 5]
    hardware:
      retries: 3  # [0, 20]
      stale_latency: 0.005  # [0.0001, 1]
      pitch_sign: 1  # 1 / -1
      yaw_sign: 1  # 1 / -1
      pitch_zero: 0.0  # [-3.14159, 3.14159]
      yaw_zero: 0.0  # [-3.14159, 3.14159]
      rest_time: 0.5  # [0, 10]
      rest_tolerance: 0.01  # [0.001, 0.04]
    serial:
      port: '/dev/ttyACM0'
      baud: 460800  # [1200, 12000000]
      timeout: 0.01  # [0.001, 1]
      handshake_timeout: 0.25  # [0.01, 10]
      reconnect_interval: 0.5  # [0, 60]
    comedi:
      device: '/dev/comedi0'
      board: 'pci1711'
      counts_per_rev: 4096  # [16, 16777216]
      ao_subdevice: -1  # [-1, 31]
      ao_range: 0  # [0, 31]
      main_channel: 0  # [0, 31]
      tail_channel: 1  # [0, 31]
      main_offset: 2.5  # [-10, 10]
      main_gain: 1.0  # [-10, 10]
      tail_offset: 2.5  # [-10, 10]
      tail_gain: 1.0  # [-10, 10]
      encoder_source: 'di_word'  # di_word / counter
      di_subdevice: -1  # [-1, 31]
      di_base_channel: 0  # [0, 31]
      di_bits: 16  # [2, 32]
      select_subdevice: -1  # [-1, 31]
      select_channel: 0  # [-1, 31]
      counter_subdevice: -1  # [-1, 31]
      pitch_counter_channel: 0  # [0, 31]
      yaw_counter_channel: 1  # [0, 31]
/**/afc_controller:
  ros__parameters:
    controller: 'afc'  # afc / pid
    rate_hz: 500.0  # [10, 2000]
    tick_mode: 'timer'  # timer / arrival
    state_rate_hz: 50.0  # [1, 2000]
    phase_lead: 0.0002  # [0, 0.001]
    phase_gain: 0.3  # [0, 1]
    u_limit: 2.5  # [0.1, 24]
    max_dt: 0.05  # [0.0001, 1]
    state_timeout: 0.2  # [0.001, 10]
    afc:
      pitch:
        lam: 3.45  # [0.05, 20]
        gamma: 8.53  # [0, 1000]
        sigma: 0.00523  # [0, 10]
        eta: 0.224  # [0, 1000]
        sigma_eps: 0.012  # [0, 10]
        chi: 2.78  # [0.001, 10]
        beta: 0.831  # [0, 100]
        e_scale: 0.387  # [0.001, 3]
        de_scale: 2.7  # [0.001, 20]
        theta_max: 20.0  # [0.001, 200]
        eps_max: 2.5  # [0.001, 50]
        observer_bandwidth: 20.6  # [0.5, 500]
        e_max: 0.464  # [0.01, 10]
        rotor_lead: 0.325  # [0, 5]
        rotor_lead_filter: 0.0475  # [0.005, 5]
        windup_share: 0.0  # [0, 1]
      yaw:
        lam: 2.86  # [0.05, 20]
        gamma: 24.4  # [0, 1000]
        sigma: 0.00449  # [0, 10]
        eta: 0.153  # [0, 1000]
        sigma_eps: 0.146  # [0, 10]
        chi: 0.742  # [0.001, 10]
        beta: 0.123  # [0, 100]
        e_scale: 0.0806  # [0.001, 3]
        de_scale: 2.83  # [0.001, 20]
        theta_max: 20.0  # [0.001, 200]
        eps_max: 2.5  # [0.001, 50]
        observer_bandwidth: 36.1  # [0.5, 500]
        e_max: 2.43  # [0.01, 10]
        rotor_lead: 0.38  # [0, 5]
        rotor_lead_filter: 0.141  # [0.005, 5]
        windup_share: 1.0  # [0, 1]
    pid:
      pitch:
        kp: 1.4  # [0, 500]
        ki: 55.5  # [0, 500]
        kd: 15.5  # [0, 500]
        derivative_cutoff_hz: 9.62  # [0.1, 500]
        windup_share: 0.4  # [0, 1]
        rotor_lead: 0.3  # [0, 5]
        rotor_lead_filter: 0.1  # [0.005, 5]
      yaw:
        kp: 10.5  # [0, 500]
        ki: 24.6  # [0, 500]
        kd: 11.9  # [0, 500]
        derivative_cutoff_hz: 1.69  # [0.1, 500]
        windup_share: 1.0  # [0, 1]
        rotor_lead: 0.25  # [0, 5]
        rotor_lead_filter: 0.1  # [0.005, 5]
/**/reference_generator:
  ros__parameters:
    rate_hz: 100.0  # [1, 2000]
    hold_until_restart: false
    prefilter_bandwidth: 2.5  # [0.05, 50]
    pitch:
      kind: 'step'  # constant / step / square / sine / triangle / multisine
      amplitude: 0.2  # [-2, 2]
      period: 20.0  # [0.1, 3600]
      offset: 0.0  # [-1, 1]
      start: 2.0  # [0, 3600]
    yaw:
      kind: 'sine'  # constant / step / square / sine / triangle / multisine
      amplitude: 0.5  # [-5.6, 5.6]
      period: 20.0  # [0.1, 3600]
      offset: 0.0  # [-2.8, 2.8]
      start: 2.0  # [0, 3600]
