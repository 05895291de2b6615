"""The safety layer: action vocabulary, geofence, gate, failsafe monitor, pre-flight checks."""
