"""The digital twin: the module runtime's own Node code in a simulated world.

``engine`` (the scenario's story, told once: :class:`~vmcbraid.twin.engine.Twin`), ``events``
(the one table of event types), ``wiring`` (the back-end interface and fast wiring: virtual
clock, in-memory links), ``faithful`` (faithful wiring: gpiozero MockFactory PWM pins in real
time), ``world`` (geometry, light, gravity), ``sensors`` (the hardware interfaces over the
world), ``links`` (virtual clock and fast links), ``scenario`` (scenario files).
"""
