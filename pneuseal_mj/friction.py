"""Joint friction of a pneumatic unit: viscous plus Coulomb (paper Section 4).

Pure arithmetic on floats or numpy arrays, compiled with numba into the MuJoCo callback
(``callback.py``) from this same source.
"""

import numpy as np


def viscous_coulomb(velocity, viscous, coulomb):
    """Viscous plus Coulomb friction opposing motion: -(c_v v + c_c sgn v).

    ``velocity`` [m/s or rad/s], ``viscous`` c_v [N s/m or N m s/rad], ``coulomb`` c_c [N or N m].
    The paper adds F_f with a plus sign in eq. (6); physically friction opposes motion, so it is
    applied with a minus sign here. sgn(0) = 0.
    """
    return -(viscous * velocity + coulomb * np.sign(velocity))
