"""The commands (``fjm-reproduce``, ``fjm-benchmark``, ``fjm-sweep``, ``fjm-tune``, ``fjm-train``,
``fjm-compile``) and the reports and figures they write."""
