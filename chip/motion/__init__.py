"""Motion data: clip format, importers, resampling, forward kinematics and the batched motion library."""
