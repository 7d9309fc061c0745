"""Visual servoing, pure: the records a control cycle passes around (:mod:`.command`),
the servo law (:mod:`.law`, :mod:`.ibvs`), the safety gate (:mod:`.safety`, which
knows nothing of the law: an import contract checks it), targets (:mod:`.targets`) and
one control cycle put together (:mod:`.loop`). No clock, no I/O: the streaming process
in :mod:`drivers.ur_control` calls them at the controller's rate.
"""
