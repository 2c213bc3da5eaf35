"""The armature link: framing, messages, topology, transports, driver, discovery, simulator (device/)."""
