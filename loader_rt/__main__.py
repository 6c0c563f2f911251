from loader_rt.cli import entry

entry()
