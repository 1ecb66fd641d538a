"""CiA 301 / CiA 402 servo drives: frame codec, joint units, SDO set-up, the cyclic master."""
