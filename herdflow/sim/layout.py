"""The simulator's array layouts: the packed parameter vector, the coefficient columns and
the episode status codes, shared by the compiled kernel (:mod:`herdflow.sim.kernel`) and the
parameter classes (:mod:`herdflow.sim.params`).

Plain Python, so that reading the parameters (a scenario check, a params file) does not
import numba.
"""

# Indices into the packed parameter vector (see SimParams.pack()).
P_DT = 0
P_VIEW_RANGE = 1
P_BODY_RADIUS = 2
P_FEAR_RANGE = 3
P_MAX_FORCE = 4
P_MASS = 5
P_MAX_SPEED = 6
P_DAMPING = 7
P_NOISE_STD = 8
P_RESTITUTION = 9
P_SHEPHERD_MASS = 10
P_SHEPHERD_DAMPING = 11
P_SHEPHERD_MAX_SPEED = 12
P_CONTACT_OFFSET = 13
P_MIN_HEADING_SPEED = 14
P_CONTACT_SEPARATION = 15
P_ALIGNMENT_MIN_SPEED = 16
N_PARAMS = 17

# Columns of the per-episode coefficient array (see Coefficients).
C_SEPARATION = 0
C_ALIGNMENT = 1
C_COHESION = 2
C_OBSTACLE = 3
C_FEAR = 4
N_COEFFS = 5

# Episode status codes.
RUNNING = 0
SUCCESS = 1
TIMEOUT = 2
