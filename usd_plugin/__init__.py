"""What USD loads for minwarp: the scene adapter (stage -> SceneSnapshot) and, later, the schema."""
