"""Cloud coordinator: network service doing the encrypted arithmetic. Never imports pmpc.control."""
