"""The digital twin: the module runtime's own Node code in a simulated world.

``world`` (geometry, light, gravity), ``sensors`` (the hardware interfaces over the world),
``links`` (virtual clock and in-memory value links), ``scenario`` (scenario files),
``engine`` (the simulation: nodes, events, auto-grow), ``faithful`` (gpiozero MockFactory mode).
"""
