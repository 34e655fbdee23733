"""Every number taken from the paper ("Influence of Particle Shape on Mechanical Behavior of
Granular Materials", PFC2D biaxial tests of random polygon clumps), with where it comes from.

Owns: the paper's constants, in SI units. Imports nothing, so every layer may use it; code
that means "the paper's value" reads it from here instead of retyping it. Comparison values
(Table 2, the results) are for reports and tests, never targets to tune towards.
"""

# §3.1 text: the sample box, the loading, the particles
BOX_WIDTH = 0.3              # [m], "a space with 600 mm height and 300 mm width"
BOX_HEIGHT = 0.6             # [m]
CONFINING_STRESS = 0.8e6     # [Pa], "isotropically compressed ... to a confining pressure of 0.8 MPa"
DIAMETER_MIN = 0.010         # [m], "particle diameter ranges from 10 to 20 mm" (uniform)
DIAMETER_MAX = 0.020         # [m]
ELEMENT_SIZE = 0.003         # [m], "the element size used was 0.003 m"
POROSITY = 0.17              # [-], §3.1: "an initial porosity of 17 %"
EDGE_COUNTS = (4, 6, 8)      # polygon edge counts n of S-1..S-3; S-4 is discs (n = 0 here)

# Table 1: input parameters
DISC_DENSITY = 2650.0        # [kg/m^3], particle density
DISC_KN = 1.0e8              # [N/m], disc normal stiffness
DISC_KS = 1.0e8              # [N/m], disc shear stiffness
DISC_FRICTION = 0.5          # [-], disc friction coefficient
WALL_KN_PLATEN = 3.0e8       # [N/m], normal stiffness of the top and bottom walls
WALL_KN_LATERAL = 3.0e7      # [N/m], normal stiffness of the lateral walls

# Table 2: parameters of the numerical samples (edge count n -> values; 0 = the disc sample S-4)
TABLE2 = {
    4: dict(porosity=0.170, particles=1470, discs=24707, alpha=0.575),
    6: dict(porosity=0.171, particles=1083, discs=23196, alpha=0.780),
    8: dict(porosity=0.170, particles=980, discs=34137, alpha=0.862),
    0: dict(porosity=0.170, particles=845, discs=845, alpha=1.0),
}
