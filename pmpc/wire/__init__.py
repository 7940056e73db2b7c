"""Sans-IO wire formats shared by both ends of every link (no I/O here)."""
