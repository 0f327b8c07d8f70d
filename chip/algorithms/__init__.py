"""Learning algorithms: PPO (Stage I, III) and distillation (Stage II); no env or sim imports."""
