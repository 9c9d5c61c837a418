"""The Table 4 scenarios and the closed-loop runner."""
