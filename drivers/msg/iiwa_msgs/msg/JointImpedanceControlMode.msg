# Joint stiffness (Nm/rad) and damping (0..1).
JointQuantity joint_stiffness
JointQuantity joint_damping
