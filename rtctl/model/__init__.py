"""Layer 1, the model: the robot, its dynamics, references, the config schema and errors.

Imports nothing else of rtctl.
"""
