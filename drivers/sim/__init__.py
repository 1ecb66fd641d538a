"""Simulated arms: physics engines behind one simulated driver (encoders and drives)."""
