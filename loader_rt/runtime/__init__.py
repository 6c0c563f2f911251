"""The real-time side: clocks, the frame scheduler, the frame loop, timing statistics."""
