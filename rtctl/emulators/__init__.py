"""Emulated CAN drives: the CiA 402 drive and the MIT motor, moving a simulated arm.

Not part of the product path: only ``rtctl emulate`` and the tests import
this package.  The emulators compose the drivers' protocol codecs and the
simulated physics (``rtctl.drivers.sim``) through their public interfaces.
"""
