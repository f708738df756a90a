"""Models: variant registry, the FaDIV-Syn network, the classical renderer."""
