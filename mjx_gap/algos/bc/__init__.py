"""Behaviour cloning of the privileged expert from trajectory-optimised demonstrations (``demos``, ``train``)."""
