"""Drake LeafSystems: sensors, controllers, monitor (wrapping the pure layers)."""
