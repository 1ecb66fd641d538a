"""CAN masters on python-can: the bus, the cyclic driver base, CiA 402 and MIT protocols."""
