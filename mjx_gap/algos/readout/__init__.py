"""Stage 2 by state reading: SPEC §10's mask encoder and GRU fitted to read the expert's privileged inputs, the frozen
expert flown on the reading (``train``)."""
