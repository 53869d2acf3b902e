# Cartesian degrees of freedom of the tool frame, as the control modes name them.
int32 X = 1
int32 Y = 2
int32 Z = 3
int32 A = 4
int32 B = 5
int32 C = 6
int32 ROT = 7
int32 TRANSL = 8
int32 ALL = 9
