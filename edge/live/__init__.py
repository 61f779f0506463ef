"""The live view: vehicles, peer tracks and the separation filter published to a Foxglove WebSocket server
(foxglove-sdk), off the control path, for a person to watch a flight or a bench run as it happens."""
