"""The job file's format, declared once, and the typed SI specs a job holds.

- :mod:`.fields`: the value types (numbers, texts, flags, rows), refusing in our words;
- :mod:`.mapping`: a mapping refusing unknown keys, and unions of mappings told apart by ``type``;
- :mod:`.schema`: the pydantic models of a job file (file units) and its JSON Schema;
- :mod:`.errors`: JobError, and pydantic's errors as ``path: message`` refusals;
- :mod:`.specs`: the frozen SI specs of tasks, criterion and segments (fresh run objects);
- :mod:`.build`: the checks that need the robot, turning a validated document into specs.

:func:`rakcd.core.job.parse.parse_job` is the entry point; it adds the YAML line of each refusal.
"""
