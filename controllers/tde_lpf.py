"""TDE with a first-order digital low-pass filter on the command, paper eqs. (33)-(35).

With w(k) = v + eps_hat - z1'''' (eq. 32) and a = lambda L / (1 + lambda L):

    F(k)   = F_f(k-1) + w(k) / beta_bar                                                (33)
    F_f(k) = a F(k) + (1 - a) F_f(k-1)                                                 (34)

(eq. 34 is the backward-Euler discretisation of F_f' = lambda (F - F_f), cutoff lambda [rad/s]).
The filtered command F_f drives the motor. Substituting (33) into (34):

    F_f(k) = F_f(k-1) + w(k) / b_bar,     b_bar = beta_bar (1 + lambda L) / (lambda L)    (35)

so, when F_f is the applied command and both forms start from the same previous command, the
sequence equals that of the plain law (32) with beta_bar replaced by b_bar, sample for sample
(up to floating-point rounding). The unfiltered F(k) = F_f(k) + (1 - a) w / beta_bar is recorded
as the signal ``F_unfiltered``. Defaults: beta_bar = 150 with lambda = 1500 rad/s gives
b_bar = 250, the paper's TDE gain.
"""

from .tde_learning import DEFAULT_LEARNING_GAINS, LEARNING_GAINS, TDELearning
from .tunables import NONNEGATIVE, POSITIVE, SCHEDULE, check


def equivalent_beta_bar(beta_bar, cutoff_rad_s, dt):
    """b_bar of eq. (35) [same units as beta_bar]."""
    lam_l = cutoff_rad_s * dt
    return beta_bar * (1.0 + lam_l) / lam_l


class TDELowPass(TDELearning):
    """Eqs. (33)-(34): TDE (with optional learning, gamma = 0 by default) behind a digital LPF.

    Args:
        dt: sample period L [s], given by the loop
        lpf_cutoff_rad_s: cutoff lambda of the command's low-pass filter, eq. (34) [rad/s]
    """

    signals = ("H_hat", "v", "xi", "eps_hat", "F_unfiltered")
    signal_units = {**TDELearning.signal_units, "F_unfiltered": "N"}

    def __init__(
        self,
        dt: POSITIVE,
        beta_bar: POSITIVE = 150.0,
        tau_c: POSITIVE = 1.0 / 15.0,
        lpf_cutoff_rad_s: POSITIVE = 1500.0,
        gamma: NONNEGATIVE = 0.0,
        tau_l: POSITIVE = 1.0 / 20.0,
        learning_gains: LEARNING_GAINS = DEFAULT_LEARNING_GAINS,
        beta_bar_schedule: SCHEDULE = None,
    ):
        self.lpf_cutoff_rad_s = check(self, "lpf_cutoff_rad_s", lpf_cutoff_rad_s)
        lam_l = self.lpf_cutoff_rad_s * dt
        self.command_filter = lam_l / (1.0 + lam_l)
        super().__init__(
            dt=dt,
            beta_bar=beta_bar,
            tau_c=tau_c,
            gamma=gamma,
            tau_l=tau_l,
            learning_gains=learning_gains,
            beta_bar_schedule=beta_bar_schedule,
        )
        # of the constant beta_bar; with a schedule, each sample's b_bar is eq. 35 of its value
        self.equivalent_beta_bar = equivalent_beta_bar(beta_bar, self.lpf_cutoff_rad_s, dt)

    def reset(self):
        super().reset()
        self._unfiltered = 0.0

    def update(self, t, y, ref):
        # previous_command holds F_f(k-1): the command applied to the plant, as TDE needs.
        filtered_prev = self.previous_command
        if self._angles is not None:
            self._gain = self.scheduled_beta_bar(y.position)
        unfiltered = filtered_prev + self.increment(y, ref) / self._gain
        filtered = self.command_filter * unfiltered + (1.0 - self.command_filter) * filtered_prev
        self._unfiltered = unfiltered
        self.previous_command = filtered
        return filtered

    def signal_values(self):
        return (self._H_hat, self._v, self._xi, self.eps_hat, self._unfiltered)
