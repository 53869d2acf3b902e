# Constant force along one degree of freedom (a DOF value): force in N, stiffness in N/m.
int32 cartesian_dof
float64 desired_force
float64 desired_stiffness
