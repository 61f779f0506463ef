"""The pure core: time-stamped inputs in, setpoints and commands out, on an injected clock."""
