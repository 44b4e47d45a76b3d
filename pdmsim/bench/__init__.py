"""The benchmark: ``suites`` (what it runs on), ``runner`` (plans, checks and executes every
method on every instance, resumably, in processes or on Ray) and ``report`` (the summary
tables and plots). ``pdmsim bench`` is its command.
"""
