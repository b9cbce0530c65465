# Consecutive outputs of the PD position servo in one message (one per encoder sample answered;
# the servo process publishes one batch per batch_size control periods, docs/nodes.md "Batched
# streams").  Sample i of every array below is the ServoCommand with the same field values.

uint8 STATE_IDLE=0     # servo not driving (torque zero)
uint8 STATE_RUNNING=1  # servo closing the loop on the setpoint
uint8 STATE_FAULT=2    # servo latched in fault (torque zero), see fault_reason

# header.stamp: ROS time of the LAST command of the batch [s, ns].
std_msgs/Header header

# ROS time each command was computed for (the ServoCommand header.stamp as sec * 10^9 + nanosec) [ns].
int64[] stamp_ns

# Motor torque command after saturation at the motor limit [N m].
float64[] torque_nm

# Torque the PD law asked for before saturation [N m].
float64[] unsaturated_torque_nm

# Tracking error, setpoint minus measured drive shaft angle [rad].
float64[] tracking_error_rad

# True when |unsaturated_torque_nm| exceeded the torque limit and torque_nm was clipped [bool].
bool[] saturated

# Servo state of each command, one of the STATE_* constants above [enum].
uint8[] state

# Sequence number of the EncoderSample each command answers [1].
uint32[] encoder_sequence

# Reason of the first command with state == STATE_FAULT in this batch, "" when there is none
# (a fault is latched: its reason holds until reset_fault) [text].
string fault_reason
