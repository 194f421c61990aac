"""Human-facing output of the design core: tables and frequency-domain figures."""
