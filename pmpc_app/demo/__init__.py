"""pmpc demo: the whole system hardware-in-the-loop, scored and drawn."""
