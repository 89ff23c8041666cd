"""The reporting stage: everything made from saved results for a reader — the comparison
tables (:mod:`.tables`), the figures (:mod:`.figures`: force sweeps, learning curves;
:mod:`.ppo_curves`: a fine-tuning run's panels), one paired episode (:mod:`.episode`) — and the
``report`` command (:mod:`.cli`). A pipeline stage: it depends on ``teleop_data`` only, and no
other package imports it."""
