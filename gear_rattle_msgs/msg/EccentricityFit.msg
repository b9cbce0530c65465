# Sinusoid fitted at the rotation frequency to the relative displacement during the unforced
# baseline (seed Section 6): x(t) ~ offset + amplitude * sin(Omega t + phase).

# header.stamp: time of the fit [s, ns].
std_msgs/Header header

# Identifier of the run whose baseline was fitted [text].
string run_id

# Fitted amplitude of the eccentricity sinusoid [rad].
float64 amplitude_rad

# Fitted phase of the eccentricity sinusoid relative to the drive shaft angle origin [rad].
float64 phase_rad

# Phase of the same sinusoid in the run's time, a sin(2 pi Omega t + time_phase_rad) with t the run's
# Eq. 1 clock; the forcing phase relative to the eccentricity sinusoid is phi - time_phase_rad [rad].
float64 time_phase_rad

# Fitted constant offset of the relative displacement [rad].
float64 offset_rad

# Root-mean-square residual of the fit [rad].
float64 residual_rms_rad

# Number of samples used in the fit [1].
uint32 n_samples

# Rotation rate at which the sinusoid was fitted [Hz].
float64 rotation_hz
