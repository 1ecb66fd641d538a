"""MIT / mini-cheetah protocol motors (CubeMars AK series): frame codec and master."""
