"""force_control: the robot's motor side (paper 2.3): IK, admittance, compensation, primitives."""
