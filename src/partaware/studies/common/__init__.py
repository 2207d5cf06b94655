"""What the studies share, below them so that each study may use it and none imports another:

- :mod:`.data`: transitions with the agent's position, and their split into familiar and novel states;
- :mod:`.params`: the typed parameters of the off-policy studies and the fitting of their sizes;
- :mod:`.variants`: a study's rows (a bonus, its code size, its extra input) and a fresh bonus for one;
- :mod:`.seeds`: the seed loop (per seed, fresh transitions and their split) and the progress bar;
- :mod:`.idm`: the one IDM training loop (a guarded Adam step) and the "within one cell of the agent" test;
- :mod:`.rollout`: a trained agent (loaded by :mod:`partaware.playback`) stepped for its frames;
- :mod:`.formats`: how numbers are written in the tables and pages;
- :mod:`.methods`: a method's name (its agent family and bonus), as the tables, legends and folders show it;
- :mod:`.bench_parts`: what both benches measure with (the machine, a device sync, a call rate, resident memory
  now and at its peak).

Nothing here imports a study.
"""
