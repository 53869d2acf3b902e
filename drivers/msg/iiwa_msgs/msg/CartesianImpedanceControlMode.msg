# Cartesian stiffness (N/m, Nm/rad) and damping (0.1..1), null-space stiffness and damping.
CartesianQuantity cartesian_stiffness
CartesianQuantity cartesian_damping
float64 nullspace_stiffness
float64 nullspace_damping
