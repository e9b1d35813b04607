"""Stage 2 by distillation: the visual actor fitted to the privileged expert's actions over DAgger rounds (``train``)."""
