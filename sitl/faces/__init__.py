"""Firmware faces: the Qdrone's physics behind a real autopilot's simulator interface.

A face owns one vehicle's state and its rotors (:mod:`sitl.model.rotors`), and speaks one
firmware's protocol: :mod:`sitl.faces.ardupilot` is ArduPilot's JSON physics interface,
:mod:`sitl.faces.px4` PX4's MAVLink simulator interface (:mod:`sitl.faces.process` their
shared process plumbing). The firmware flies the vehicle; the face answers each of its
actuator outputs with the state one physics step later, so the firmware's clock is the
face's (lockstep).
"""
