# Consecutive samples of both shaft encoders in one message (the servo process publishes one
# batch per batch_size control periods, docs/nodes.md "Batched streams"); sample i of every
# array below is the EncoderSample with the same field values.  All arrays have one element per
# sample, in the order the samples were read (increasing hardware stamp).

# header.stamp: ROS time of the LAST sample of the batch [s, ns];
# header.frame_id: name of the encoder source (e.g. "rig" or "sim") [text].
std_msgs/Header header

# Encoder resolution used for the conversion to angles, the same for all samples [counts/rev].
uint32 counts_per_rev

# ROS time of each sample (the EncoderSample header.stamp as sec * 10^9 + nanosec) [ns].
int64[] stamp_ns

# Hardware clock stamp of each sample, taken by the I/O controller [ns since controller start].
uint64[] hardware_stamp_ns

# Sequence number of each sample as sent by the I/O controller [1]; wraps at 2^32.
uint32[] sequence

# Raw quadrature counts of the drive shaft encoder, unwrapped [counts].
int64[] counts_drive

# Raw quadrature counts of the driven shaft encoder, unwrapped [counts].
int64[] counts_driven

# Unwrapped drive shaft angle, 2*pi*counts_drive/counts_per_rev [rad].
float64[] drive_angle_rad

# Unwrapped driven shaft angle, 2*pi*counts_driven/counts_per_rev [rad].
float64[] driven_angle_rad
