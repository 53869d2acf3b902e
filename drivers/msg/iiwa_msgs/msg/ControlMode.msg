# The values of ConfigureControlMode.control_mode.
int32 POSITION_CONTROL = 0
int32 JOINT_IMPEDANCE = 1
int32 CARTESIAN_IMPEDANCE = 2
int32 DESIRED_FORCE = 3
int32 SINE_PATTERN = 4
