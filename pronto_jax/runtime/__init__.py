"""Run-time services below everything else: atomic result files (:mod:`.io`), the on-disk cache
of compiled programs (:mod:`.exec_cache`) and the memory estimate of a solve (:mod:`.memory`).

No domain code: nothing here knows what a vehicle or a mission is.
"""
