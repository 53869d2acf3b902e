# Sequence number, acquisition time (seconds + nanoseconds since the epoch), coordinate frame.
uint32 seq
time stamp
string frame_id
