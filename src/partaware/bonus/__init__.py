"""Exploration bonuses as plug-ins.

- :mod:`.base`: the interface the trainer drives (:class:`~.base.Bonus`), the transitions a bonus reads, and
  :func:`~.base.register`;
- :mod:`.frames`: the optional interface the studies call on frames outside a rollout (:class:`~.frames.FrameBonus`);
- :mod:`.registry`: the one list of bonuses: build one by name, import a user's plugin, check a config;
- :mod:`.rnd` (RND, with an optional extra-input source, :mod:`.extra_input`), :mod:`.attention` (the IDM and
  the code z), :mod:`.idm_input` (the IDM as RND's source), :mod:`.part_rnd` (the paper's method and its
  ablations), :mod:`.oracle` (the true-cell control), :mod:`.icm` (ICM), :mod:`.pretrained` (a frozen IDM's file).
"""
