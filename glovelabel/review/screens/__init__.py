"""The reviewer's screens: the main screen, the help screen and the modal dialogs."""
