# One value per joint of the 7-axis arm.
float32 a1
float32 a2
float32 a3
float32 a4
float32 a5
float32 a6
float32 a7
