# Elastic material of a flexible object (isotropic, linear elastic).

float64 density          # [kg/m^3] mass density, > 0
float64 youngs_modulus   # [Pa] Young's modulus E, > 0
float64 poisson_ratio    # [-] Poisson's ratio nu, in [0, 0.5); 0 means "not given" (0.49 assumed)
