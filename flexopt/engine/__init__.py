"""The design engine shared by every design family: one standard program with its backends
(:mod:`flexopt.engine.conic`), one minimum-time search (:mod:`flexopt.engine.search`) and one
dense verification of limits with its refinement loop (:mod:`flexopt.engine.verify`)."""
