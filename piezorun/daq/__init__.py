"""What is simulated around the stage: converters, filters, amplifier, sensors."""
