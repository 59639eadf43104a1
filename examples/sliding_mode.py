r"""A controller of one's own: time-delay control with a sliding-mode switching action.

Not in the paper: the switching term of Jin, Chang, Lee et al., "Robust compliant motion control
of robot with nonlinear friction using time-delay estimation" (IEEE Trans. Ind. Electron. 56(1),
2009), and Kali et al., "Time delay estimation based super-twisting control" (2018), put on the
paper's fourth-order model z1'''' = H + beta_bar F (its eq. 22). The time-delay estimate cancels
H; what it misses (the TDE error) is pushed back onto the sliding surface

    s = e''' + (3 / tau_s) e'' + (3 / tau_s^2) e' + (1 / tau_s^3) e,    e = z_d - z1,

(poles of the sliding dynamics at (1 + tau_s s)^3) by a switching term smoothed inside a boundary
layer of width ``boundary`` (a saturation, so the command does not chatter):

    v    = z_d'''' + (3/tau_s) e''' + (3/tau_s^2) e'' + (1/tau_s^3) e' + gain sat(s / boundary)
    F(k) = F(k-1) + (v - z1''''(k)) / beta_bar,        clamped to +-max_force_n

On the surface, s' = -gain sat(s / boundary) + (TDE error): any TDE error below ``gain`` is
rejected. It is written the way a user writes a first controller -- plain floats, ``max``,
``min``, ``math`` and ``if`` -- so it is not vectorized: a batch runs one instance per
simulation (docs/CONTROLLERS.md says what that costs).

    pneuseal simulate --controller examples/sliding_mode.py:SlidingModeTDE
    pneuseal simulate --controller examples/sliding_mode.py:SlidingModeTDE \
        --controller-option gain=3000
"""

import math


class SlidingModeTDE:
    """TDE with a sliding-mode switching action in a boundary layer (Jin et al. 2009).

    Args:
        dt: sample period L [s], given by the loop
        beta_bar: nominal input gain beta_bar of z1'''' = H + beta_bar F [rad/s^4/N]
        tau_s: time constant of the sliding dynamics' poles (1 + tau_s s)^3 [s]
        gain: switching gain, the largest TDE error rejected [rad/s^4]
        boundary: boundary layer width of the sliding variable s [rad/s^3]
        max_force_n: motor force limit [N]
    """

    signals = ("s",)
    signal_units = {"s": "rad/s^3"}

    def __init__(
        self,
        dt,
        beta_bar: float = 250.0,
        tau_s: float = 1.0 / 15.0,
        gain: float = 4000.0,
        boundary: float = 20.0,
        max_force_n: float = 5000.0,
    ):
        if not (beta_bar > 0 and tau_s > 0 and gain >= 0 and boundary > 0 and max_force_n > 0):
            raise ValueError("beta_bar, tau_s, boundary and max_force_n must be > 0 and gain >= 0")
        self.dt = dt
        self.beta_bar, self.tau_s, self.gain = beta_bar, tau_s, gain
        self.boundary, self.max_force_n = boundary, max_force_n
        self.l1, self.l2, self.l3 = 3.0 / tau_s, 3.0 / tau_s**2, 1.0 / tau_s**3
        self.reset()

    def reset(self):
        self.previous_command = 0.0
        self.s = 0.0

    def start_from(self, command_n):
        self.previous_command = float(command_n)

    def update(self, t, y, ref):
        e0 = ref[0] - y.position
        e1 = ref[1] - y.velocity
        e2 = ref[2] - y.acceleration
        e3 = ref[3] - y.jerk
        self.s = s = e3 + self.l1 * e2 + self.l2 * e1 + self.l3 * e0
        saturated = max(-1.0, min(1.0, s / self.boundary))
        v = ref[4] + self.l1 * e3 + self.l2 * e2 + self.l3 * e1 + self.gain * saturated
        command = self.previous_command + (v - y.snap) / self.beta_bar
        if not math.isfinite(command):
            return command  # the loop stops this simulation and says why
        command = max(-self.max_force_n, min(self.max_force_n, command))
        self.previous_command = command
        return command

    def signal_values(self):
        return (self.s,)
