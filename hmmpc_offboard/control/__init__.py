"""Pure control maths: numpy in, numpy out. No clocks, no I/O, no sockets."""
