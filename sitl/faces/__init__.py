"""Firmware faces: the Qdrone's physics behind a real autopilot's simulator interface.

A face owns one vehicle's state and its rotors (:mod:`sitl.model.rotors`), and speaks one
firmware's protocol: :mod:`sitl.faces.ardupilot` is ArduPilot's JSON physics interface,
:mod:`sitl.faces.px4` PX4's MAVLink simulator interface, over TCP or, HITL, a serial port
(:mod:`sitl.faces.serial_port`); :mod:`sitl.faces.process` is their shared process plumbing.
The firmware flies the vehicle; the face answers each of its actuator outputs with the state
one physics step later, so the firmware's clock is the face's (lockstep; a flight controller
in HITL keeps its own clock and the face the wall clock). :mod:`sitl.faces.step_response`
sets a face's flight beside the paper's inner loop given the same steps.
"""
