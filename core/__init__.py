"""barrierless: a Drake-based vision SSM cell: simulate, run and verify."""
