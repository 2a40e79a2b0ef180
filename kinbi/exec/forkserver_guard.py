"""Imported by the ``forkserver`` of a local pool only (``set_forkserver_preload``): the
server process gets SIGTERM when the driver that started it exits, killed outright
included (Linux), so that it never outlives a command; its workers follow it
(:func:`kinbi.workers.die_with_parent`, and each watches the driver itself)."""

from kinbi.workers import die_with_parent

die_with_parent()
