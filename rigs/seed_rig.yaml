# The seed rig: Ottewill, Neild, Wilson, J. Sound Vib. 321 (2009) 913-935 ("the seed").
# Format: gear-rattle-rig/1 (schema, units and ranges: analysis/src/gear_rattle_analysis/params.py).
# SI units and radians everywhere; each key carries its unit.  "seed Sec. x" = stated in the
# paper; "chosen" = the paper leaves it out, the justification follows.
# Required: format, every key of rig: (alignment_rad may be null: unknown) and every key of drive:
# (a torque limit or gain nobody wrote is never taken from a default).  Optional, key by key, with
# the values below as defaults: name, model: (modelling choices), effects: (a simulated rig's
# hidden truth, all off) and noise:.  The centre distance must let the teeth mesh:
# module * teeth <= centre_distance_m <= module * (teeth + 2).  UTF-8 text, at most 1 MiB.
format: gear-rattle-rig/1
name: seed rig

rig:
  teeth: 18                          # [1] seed Sec. 2.1: module 6, 108 mm pitch diameter -> z = 108/6
  module_m: 0.006                    # [m] seed Sec. 2.1
  pressure_angle_rad: 0.3490658503988659  # [rad] 20 deg, chosen: BS436 standard for module-6 spur gears
  centre_distance_m: 0.1115          # [m] seed Sec. 2.1: standard 0.108 m + 3.5 mm (backlash enlarged)
  backlash_rad: 0.03                 # [rad] seed Sec. 2.1: full backlash 3e-2 rad (half beta = 0.015 rad)
  eccentricity_drive_m: 4.826e-5     # [m] seed Sec. 3.2.2 (Sec. 2.1 swaps the two values; 3.2.2 is used)
  eccentricity_driven_m: 5.588e-5    # [m] seed Sec. 3.2.2
  alignment_rad: 3.141592653589793   # [rad] Psi = pi: case C, the largest eccentricity sinusoid (Fig. 2c)
  damping_nms_per_rad: 0.007         # [N m s/rad] seed Sec. 2.1: run-down tests, c ~ 0.007
  driven_inertia_kgm2: 2.593e-3      # [kg m^2] chosen: I = c / (delta Omega) = 0.007 / 2.7 (Eq. 36, delta = 2.7 at 1 Hz)
  driven_mass_kg: 0.54               # [kg] chosen: steel gear 108 mm x 7.5 mm face + hub (gravity term m g E2, Eq. 25)
  encoder_counts_per_rev: 40000      # [counts/rev] seed Sec. 2.1: 10,000 pulses/rev, quadrature
  sample_rate_hz: 1000.0             # [Hz] seed Sec. 2.2: 12-point 0.012 s moving average -> 1 kHz sampling

model:
  contact_stiffness_nm_per_rad: 259.3   # [N m/rad] chosen: kappa = k / (I Omega^2) = 1e5 (Eq. 36); contact mode
                                        #   sqrt(k/I) = 50 Hz, resolved by the 1 kHz encoders, kappa >> 4 pi^2 (Eqs. 47-48)
  contact_damping_nms_per_rad: 0.185    # [N m s/rad] chosen: zeta = 0.113 of the contact mode, restitution ~0.7 (dry steel)
  restitution: 0.7                      # [1] chosen: impact law of Eqs. 49-50 (the analysis model; not used by the truth)
  gravity_m_per_s2: 9.81                # [m/s^2]

drive:
  drive_inertia_kgm2: 4.0e-3            # [kg m^2] chosen: servomotor rotor + drive shaft + drive gear
  torque_limit_nm: 5.5                  # [N m] seed Sec. 2.1: 5.5 N m servomotor
  servo_kp_nm_per_rad: 142.0            # [N m/rad] chosen: sqrt(Kp/J) / 2 pi = 30 Hz loop bandwidth (30x the forcing)
  servo_kd_nms_per_rad: 1.06            # [N m s/rad] chosen: damping ratio Kd / (2 sqrt(Kp J)) = 0.70
  velocity_filter_hz: 200.0             # [Hz] chosen: first-order filter on the differentiated encoder angle
  control_rate_hz: 1000.0               # [Hz] chosen: 1 kHz servo loop (dSpace 1104 in the seed)
  max_eps_rad: 0.8                      # [rad] accepted forcing amplitude (seed sweep: 0.39..0.46)
  max_rotation_hz: 5.0                  # [Hz] accepted gross rotation rate (seed: 1 Hz)
  max_acceleration_rad_per_s2: 200.0    # [rad/s^2] accepted setpoint acceleration (seed peak: 0.46 (2 pi)^2 = 18)

effects:                                # hidden truth of a simulated rig: all off for the seed rig
  tooth_error_rms_rad: 0.0              # [rad] RMS of the tooth error STE beyond the eccentricity sinusoid
                                        #   (seed Sec. 2.1: profile 5.1e-6 m, tooth-to-tooth 7.6e-6 m -> ~1e-4 rad / r_b)
  tooth_error_seed: 1                   # [1] seed of the per-tooth random errors
  coulomb_friction_nm: 0.0              # [N m] dry friction on the driven shaft (tanh-regularised, 0.01 rad/s)
  actual_damping_nms_per_rad: null      # [N m s/rad] true viscous damping if it differs from rig.damping_nms_per_rad
  servo_bandwidth_hz: null              # [Hz] true drive loop bandwidth: J1_true = J1 (30 Hz / f)^2, feedforward nominal
  drive_cogging_torque_nm: 0.0          # [N m] cogging torque T sin(N theta1) on the drive motor (harmonic distortion)
  drive_cogging_order: 2                # [1] N: cogging cycles per drive revolution
  servo_delay_s: 0.0                    # [s] the drive's fluctuation follows its command this late (pure lag)
  actual_backlash_rad: null             # [rad] true full backlash if it differs from rig.backlash_rad
  driven_torque_ripple_nm: 0.0          # [N m] torque ripple R sin(n theta2) on the driven shaft (no candidate models it)
  driven_torque_ripple_order: 3         # [1] its order n per revolution of the driven shaft

noise:
  seed: 0                               # [1] seed of all simulated noise
  torque_noise_nm: 2.0e-3               # [N m] white motor torque noise, standard deviation per 1 ms control period
