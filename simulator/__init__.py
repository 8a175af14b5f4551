"""PyBullet simulator of differential-drive robots, driven over Zenoh (simulator.service)."""
