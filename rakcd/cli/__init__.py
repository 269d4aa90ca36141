"""The `rakc` command line: how a person drives the rakcd daemon over its control socket.

Modules: `client` (JSON-lines socket client), `render` (text for humans), `main` (argparse and
the commands), `demo` (the self-contained `rakc demo`).
"""
