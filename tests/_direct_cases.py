"""Known-answer cases of the minimum-time task (docs/design-notes.md §1), shared by the direct,
robustness and baseline tests."""

from flexopt.plant import TransferFunctionPlant

#: eq. (17) as printed
PRINTED = TransferFunctionPlant([92.5, 0.0, -4.924e6, 0.0, 1.163e10], [1.0, 0.0, 56780.0, 0.0, 1.307e8, 0.0, 0.0])
YF = -0.35
TAU_MAX = 6.139e-3  # the exact case's peak torque [N m]
RIGID_BOUND = 1.601  # 2 sqrt(|yf|/(g tau_max)), docs/design-notes.md §1
