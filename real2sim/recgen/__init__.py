"""RecGen: joint shape + Sim(3) pose generation with rectified flow (torch); the paper and the
README section "The RecGen reconstructor" describe it."""
