"""What is simulated: the piezo stack with hysteresis and the flexure mechanics."""
