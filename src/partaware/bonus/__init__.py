"""Exploration bonuses as plug-ins: :mod:`.base` (the interface and :func:`~.base.register`),
:mod:`.registry` (build one by name), :mod:`.rnd`, :mod:`.attention` (the IDM and the code z),
:mod:`.part_rnd` (the paper's method and its ablations), :mod:`.pretrained` (a frozen IDM's file)."""
