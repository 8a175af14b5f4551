"""The common runtime of every service: Zenoh flags and configs (``flags``), the process of a
service's ``main`` (``daemon``), the ring channels of the state streams (``rings``) and the
generated secure configurations (``security``)."""
