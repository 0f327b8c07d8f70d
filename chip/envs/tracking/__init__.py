"""Stage-I motion-tracking environment (``env.TrackingEnv``) and its pure reward/observation/termination terms."""
