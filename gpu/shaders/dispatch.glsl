// Flat work-group numbering of the 1-D passes: groups are laid out (x, y) so that large images
// stay under the 65535 groups a dispatch may have per dimension; z numbers the flow layer.
int flat_group() {
    return int(gl_WorkGroupID.y * gl_NumWorkGroups.x + gl_WorkGroupID.x);
}

int flat_invocation() {
    return flat_group() * LOCAL + int(gl_LocalInvocationID.x);
}
