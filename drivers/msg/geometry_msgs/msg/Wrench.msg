# Force (N) and torque (Nm).
Vector3 force
Vector3 torque
