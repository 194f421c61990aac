"""Physics backends: the plant as the simulator of a real autopilot's SITL build.

One module per simulator protocol; each maps the firmware's outputs to actuator
setpoints through the vehicle file's output map and answers with the one sensor
model (:mod:`sitl_plant.sensors`).
"""
