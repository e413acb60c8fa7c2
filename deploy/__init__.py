"""The user-facing layer on top of spec/agent/hub/env: the ``mtlplan`` command and its tools."""
