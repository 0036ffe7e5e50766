"""Problem-file fragments shared by the CLI tests (TOML text; tests append tables or ``replace`` lines)."""

#: the paper's printed transfer function (17) as a ``[plant]`` table
PLANT_EQ17 = """
[plant]
num = [92.5, 0.0, -4.924e6, 0.0, 1.163e10]
den = [1.0, 0.0, 56780.0, 0.0, 1.307e8, 0.0, 0.0]
"""

#: a short path-following problem (0.5 s, linear model, printed gain (30))
PATH_SHORT = """
[path]
speed = 1.0
yf = 0.39269908169872414
omega_d = 20.0
duration = 0.5
model = "linear"
compare = false
[path.timing]
law = "smooth"
k = 10.0
[path.lqr]
preset = "eq30"
"""
