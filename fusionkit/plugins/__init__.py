"""Built-in plugins, each in its own folder, registered through fusionkit's entry points."""
