"""System identification: DMDc and HAVOK (black box), RLS mass + FFT length and a grey-box fit
of the planar pendulum model (white/grey box). Pure numpy/scipy; no I/O."""
