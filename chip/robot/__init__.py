"""Robot descriptions (currently the Unitree G1 29-DoF)."""
