# A sinusoidal force along one degree of freedom: Hz, N, N/m.
int32 cartesian_dof
float64 frequency
float64 amplitude
float64 stiffness
