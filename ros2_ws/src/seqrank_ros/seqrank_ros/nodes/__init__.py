"""The nodes of the suite: sim (the UR driver stand-in), motion, policy, preference, teacher."""
