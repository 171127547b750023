"""MAVLink 2 pieces both the vehicle and the ground station use: constants, framing, scanning,
signing and the libc socket calls kernels make."""
