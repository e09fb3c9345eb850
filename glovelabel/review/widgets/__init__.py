"""The reviewer's widgets: the frame view (half-block cells), the status bar, the filmstrip."""
