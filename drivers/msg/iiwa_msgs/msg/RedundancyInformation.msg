# Arm configuration of a Cartesian pose: elbow angle e1, status and turn bits (-1 = unset).
float64 e1
int32 status
int32 turn
