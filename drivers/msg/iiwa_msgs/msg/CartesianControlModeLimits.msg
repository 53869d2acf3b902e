# Limits of a compliant mode; each quantity is x, y, z in mm (N, mm/s) and a, b, c in rad (Nm, rad/s).
# A quantity is applied only when all six values are > 0.
CartesianQuantity max_path_deviation
CartesianQuantity max_control_force
bool max_control_force_stop
CartesianQuantity max_cartesian_velocity
