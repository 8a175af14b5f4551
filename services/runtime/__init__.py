"""The common runtime of every service: Zenoh flags and configs, the process set-up of a
service's ``main`` and the generated secure configurations."""
