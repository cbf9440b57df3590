"""The applications: the ``cred`` command line, the person-in-the-loop session (terminal and web page),
map building from OSM data, the learned reward's export, and plots."""
