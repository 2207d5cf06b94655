"""Network pieces every learner and bonus shares: layer initialisation and the Nature convs
(:mod:`.layers`), running statistics (:mod:`.normalize`), the guarded optimiser step (:mod:`.optim`) and
compute precision (:mod:`.precision`). Nothing here knows an agent family, an environment or a bonus."""
