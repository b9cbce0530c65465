# Health of one node / driver of the rig suite, published periodically and on change.

uint8 LEVEL_OK=0     # all fine
uint8 LEVEL_WARN=1   # degraded (e.g. sequence gaps, rejected datagrams), still running
uint8 LEVEL_FAULT=2  # stopped or unsafe, see faults

# header.stamp: time of the status [s, ns].
std_msgs/Header header

# Overall level, one of the LEVEL_* constants above [enum].
uint8 level

# Name of the node (or driver) reporting [text].
string node

# Active faults / warnings, one short text each; empty when level == LEVEL_OK [text].
string[] faults

# Datagrams from the I/O controller accepted (valid checksum, in sequence) since start [1].
uint64 datagrams_accepted

# Datagrams rejected (bad checksum, malformed, stale) since start [1].
uint64 datagrams_rejected

# Number of gaps found in the sample sequence numbers since start [1].
uint64 sequence_gaps

# Messages received but not yet processed [1]: a recorder's messages taken from the middleware and
# not yet on disk (in its writer queue or its open chunk); 0 for nodes without such a queue.  The
# lockstep flow control counts datagrams_accepted (on disk) + datagrams_rejected (lost) +
# messages_queued of the recorder as the messages it has taken.
uint64 messages_queued

# Free-form detail (e.g. driver endpoint, last error) [text].
string detail
