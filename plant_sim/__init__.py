"""Plant simulator: a pymunk world whose emulated CORE2 boards speak rosserial over ptys."""
