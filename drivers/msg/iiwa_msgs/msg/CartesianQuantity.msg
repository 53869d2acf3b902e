# One value per Cartesian degree of freedom: x, y, z (translation) and a, b, c (rotation).
float32 x
float32 y
float32 z
float32 a
float32 b
float32 c
