"""The link to the rig firmware: ports, the serial transport and the RigLink."""
