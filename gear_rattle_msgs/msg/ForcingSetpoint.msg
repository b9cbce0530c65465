# Commanded drive gear motion for one servo tick: constant rotation plus a sinusoidal
# displacement fluctuation (seed paper Eq. 1), with the run protocol segment it belongs to.

uint8 SEGMENT_IDLE=0      # no run active; drive held / not rotating
uint8 SEGMENT_BASELINE=1  # unforced rotation at rotation_hz (eccentricity identification)
uint8 SEGMENT_RAMP=2      # forcing amplitude ramping from 0 to eps_rad
uint8 SEGMENT_FORCING=3   # full forcing at eps_rad, phase_rad

# header.stamp: time the setpoint applies to [s, ns].
std_msgs/Header header

# Commanded drive shaft angle, unwrapped [rad].
float64 drive_angle_rad

# Commanded drive shaft angular velocity [rad/s].
float64 drive_velocity_rad_per_s

# Commanded drive shaft angular acceleration [rad/s^2].
float64 drive_acceleration_rad_per_s2

# Forcing (displacement fluctuation) amplitude eps currently commanded (ramped value during RAMP) [rad].
float64 eps_rad

# Forcing phase phi relative to the drive shaft angle origin [rad], in [0, 2*pi).
float64 phase_rad

# Nominal gross rotation rate Omega/(2*pi) of the drive shaft [Hz = rev/s].
float64 rotation_hz

# Current run protocol segment, one of the SEGMENT_* constants above [enum].
uint8 segment

# Identifier of the run this setpoint belongs to ("" when idle) [text].
string run_id

# Time since the start of the current segment [s].
float64 segment_time_s
