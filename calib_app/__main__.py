from calib_app.cli import entry

entry()
