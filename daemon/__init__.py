"""backhoe: the field controller of a product-model-driven automated hydraulic excavator.

The daemon reads the machine's sensors over CAN, plans the bucket-tip trajectory, solves the
inverse kinematics, closes the joint loops and writes ISO 11783-7 valve commands. See
DESIGN.md for the architecture; `daemon.app` and `daemon.lockstep` (the controller wired to the
simulator) are the only modules that wire concrete parts, with the CLI.
"""

__version__ = "0.1.0"
