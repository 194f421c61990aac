"""Physics backends: the plant serving a real autopilot as its simulator."""
