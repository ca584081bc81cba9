"""One way to reach a rig: load and open an I/O backend (spawn a virtual rig process or connect
to a running rig) and the carrier, CPU and process plan of the virtual rig that `rig run` starts."""
