"""The checks: one module per rubric item (``rubric``), each scoring in the grader's process
what the sandbox answered (``task_outcome`` reads an answer, ``judgements`` holds what several
checks quote, ``async_script``, ``callback_form``, ``loop_form`` and ``trace_reading`` read
the scheduling traces)."""
