"""Human-facing output of the design core: the paper's reproduction, tables and frequency-domain figures."""
