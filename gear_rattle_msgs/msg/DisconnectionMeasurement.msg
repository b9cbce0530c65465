# Measured gear disconnection in one forcing period (one revolution at the forcing frequency).
# The relative displacement x is drive minus driven angle, x = 0 at mid-backlash.

# header.stamp: time the measurement was published [s, ns].
std_msgs/Header header

# Identifier of the run the period belongs to [text].
string run_id

# Index of the forcing period within the run's forcing segment, from 0 [1].
uint32 period_index

# Start time of the period (ROS time, sim or hardware derived) [s, ns].
builtin_interfaces/Time period_start_time

# Disconnection amplitude: how far the driven gear moved away from the positive-drive flank
# in this period [rad]; 0 when the gears stayed in contact.
float64 amplitude_rad

# Phase of the forcing relative to the identified eccentricity sinusoid [rad], in [0, 2*pi).
float64 phase_rel_rad

# Forcing amplitude eps in force during the period [rad].
float64 eps_rad

# True when the driven gear traversed the backlash and hit the far (back) flank [bool].
bool far_flank_hit
