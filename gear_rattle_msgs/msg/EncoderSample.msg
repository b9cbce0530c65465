# One sample of both shaft encoders, as read from the rig I/O controller (or the simulated rig).
# Angles are positive in the direction of gross rotation for both shafts (DESIGN.md, Conventions).

# header.stamp: ROS time at which the bridge received/published the sample [s, ns];
# header.frame_id: name of the encoder source (e.g. "rig" or "sim").
std_msgs/Header header

# Hardware clock stamp of the sample, taken by the I/O controller [ns since controller start].
uint64 hardware_stamp_ns

# Sequence number of the sample as sent by the I/O controller [1]; wraps at 2^32.
uint32 sequence

# Raw quadrature counts of the drive shaft encoder, unwrapped (not reset per revolution) [counts].
int64 counts_drive

# Raw quadrature counts of the driven shaft encoder, unwrapped [counts].
int64 counts_driven

# Encoder resolution used for the conversion below [counts/rev] (40000 on the seed rig).
uint32 counts_per_rev

# Unwrapped drive shaft angle, 2*pi*counts_drive/counts_per_rev [rad].
float64 drive_angle_rad

# Unwrapped driven shaft angle, 2*pi*counts_driven/counts_per_rev [rad].
float64 driven_angle_rad
