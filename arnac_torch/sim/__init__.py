"""The closed loop: trajectories, scenarios, the rollout (:mod:`.simulation`) and its compiled
form."""
