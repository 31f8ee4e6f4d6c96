from sketchify.cli import entry

entry()
