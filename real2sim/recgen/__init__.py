"""RecGen (DESIGN §6): joint shape + Sim(3) pose generation with rectified flow (torch)."""
