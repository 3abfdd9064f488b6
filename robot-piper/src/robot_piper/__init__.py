"""The AgileX PiPER arm over CAN."""
