"""Virtual bench devices on real pseudo-terminals (and a virtual microphone stream).

They speak the same protocols as the hardware, so the real drivers and pyserial run
unchanged against them: in tests, and in ``hopperlab bench acquire --simulate``.
"""
