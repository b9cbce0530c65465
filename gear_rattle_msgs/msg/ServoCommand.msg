# Output of the PD position servo for the drive motor, one per encoder sample answered.

uint8 STATE_IDLE=0     # servo not driving (torque zero)
uint8 STATE_RUNNING=1  # servo closing the loop on the setpoint
uint8 STATE_FAULT=2    # servo latched in fault (torque zero), see fault_reason

# header.stamp: time the command was computed [s, ns].
std_msgs/Header header

# Motor torque command after saturation at the motor limit [N m].
float64 torque_nm

# Torque the PD law asked for before saturation [N m].
float64 unsaturated_torque_nm

# Tracking error, setpoint minus measured drive shaft angle [rad].
float64 tracking_error_rad

# True when |unsaturated_torque_nm| exceeded the torque limit and torque_nm was clipped [bool].
bool saturated

# Servo state, one of the STATE_* constants above [enum].
uint8 state

# Human-readable reason when state == STATE_FAULT, else "" [text].
string fault_reason

# Sequence number of the EncoderSample this command answers [1] (for latency / loop checks).
uint32 encoder_sequence
