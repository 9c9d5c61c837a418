"""What runs on the real-time board: reference, feedforward, compensator, observer, ISS, RLS."""
